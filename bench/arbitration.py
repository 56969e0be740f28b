"""Cost of one arbitration tick and of encoding/decoding a policy reply.

Run: .venv/bin/python bench/arbitration.py  (target: arbitration p99 < 50 us)
"""

from __future__ import annotations

import time

import numpy as np

from server.core.arbitration import ArbitrationConfig, ArbitrationState, arbitrate, mode_from_name
from server.core.protocol import InferReply, decode, encode


def percentiles_us(samples_s: list[float]) -> tuple[float, float, float]:
    us = np.asarray(samples_s) * 1e6
    return float(np.percentile(us, 50)), float(np.percentile(us, 99)), float(us.max())


def bench_arbitration(n: int = 20000) -> None:
    rng = np.random.default_rng(0)
    config = ArbitrationConfig()
    humans = rng.uniform(-1, 1, (n, 7))
    policies = rng.uniform(-1, 1, (n, 7))
    for name in ("blendagger", "hg_dagger", "only_magnitude"):
        mode = mode_from_name(name)
        state = ArbitrationState.initial(config.groups)
        samples = []
        for i in range(n):
            t0 = time.perf_counter()
            out = arbitrate(humans[i], policies[i], 0.7, state, mode, config)
            samples.append(time.perf_counter() - t0)
            state = out.state
        p50, p99, worst = percentiles_us(samples[1000:])
        print(f"arbitrate[{name:>14}]  p50 {p50:6.1f} us  p99 {p99:6.1f} us  max {worst:7.1f} us  (n={n})")


def bench_codec(n: int = 5000) -> None:
    reply = InferReply(
        request_id=1,
        actions=np.random.default_rng(0).uniform(-1, 1, (16, 7)),
        confidence=0.8,
        uncertainty=0.2,
        timings_ms={"infer": 10.0, "knn": 0.2},
        checkpoint_id="bench",
    )
    enc, dec = [], []
    for _ in range(n):
        t0 = time.perf_counter()
        frame = encode(reply)
        t1 = time.perf_counter()
        decode(frame)
        t2 = time.perf_counter()
        enc.append(t1 - t0)
        dec.append(t2 - t1)
    for label, samples in (("encode", enc), ("decode", dec)):
        p50, p99, worst = percentiles_us(samples[500:])
        print(
            f"InferReply {label} ({len(frame)} B)  p50 {p50:6.1f} us  p99 {p99:6.1f} us  max {worst:7.1f} us"
        )


if __name__ == "__main__":
    bench_arbitration()
    bench_codec()
