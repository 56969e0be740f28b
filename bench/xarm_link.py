"""The xArm link's cost per control tick: how much of the 33 ms period the SDK's round trips take.

Usage: .venv/bin/python bench/xarm_link.py --station FILE [--ticks 300]

Connects the station's xArm (``adapter = "xarm"``, or ``xarm_fake`` for the in-process fake),
configures it as the server does (fence, reduced mode, velocity mode), and runs ``--ticks``
ticks at the arm's control rate of what the control loop asks of the adapter: ``observe()``
then ``command()`` of the hold-still action (zero velocity, the gripper where it is: the arm
does not move). Prints p50/p99/max of each SDK call, of ``observe`` and ``command``, and of
the whole tick's adapter time against the period. Run it with the arm enabled and still, the
e-stop within reach; on a real arm the figures are the network's and the controller's.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robot_adapters.hold_still_policy import HoldStillPolicy
from robot_adapters.xarm import XArmAdapter
from robot_adapters.xarm_state import FINGER_OPEN_M, open_api
from server.cli.station_build import xarm_config
from server.cli.station_file import load_station_file


class TimedApi:
    """Forwards to the SDK object; records each call's wall time [s] by name."""

    def __init__(self, api: Any, times: dict[str, list[float]]) -> None:
        self._api = api
        self._times = times

    def __getattr__(self, name: str) -> Any:
        target = getattr(self._api, name)
        if not callable(target):
            return target

        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return target(*args, **kwargs)
            finally:
                self._times[name].append(time.perf_counter() - started)

        return timed


def _row(name: str, samples_s: list[float]) -> str:
    ms = np.asarray(samples_s) * 1000.0
    p50, p99 = np.percentile(ms, [50, 99])
    return f"  {name:<28} n={len(ms):<6} p50 {p50:7.3f} ms   p99 {p99:7.3f} ms   max {ms.max():7.3f} ms"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--station", type=Path, required=True, help="station file with adapter = xarm or xarm_fake"
    )
    parser.add_argument("--ticks", type=int, default=300)
    args = parser.parse_args()
    setup = load_station_file(args.station)
    if setup.adapter not in ("xarm", "xarm_fake"):
        print(
            f"{args.station}: adapter {setup.adapter!r}; this benchmark needs an xArm station",
            file=sys.stderr,
        )
        return 2
    base = xarm_config(setup)
    sdk_times: dict[str, list[float]] = defaultdict(list)
    config = type(base)(**{**base.__dict__, "api_factory": lambda ip: TimedApi(open_api(base), sdk_times)})
    adapter = XArmAdapter(config)
    policy = HoldStillPolicy(adapter.spec.observation_shapes, FINGER_OPEN_M)
    period_s = 1.0 / config.control_rate_hz
    observe_s: list[float] = []
    command_s: list[float] = []
    with adapter:
        adapter.reset()
        sdk_times.clear()  # setup calls are not per-tick costs
        deadline = time.monotonic()
        for _ in range(args.ticks):
            started = time.perf_counter()
            observation = adapter.observe()
            observed = time.perf_counter()
            adapter.command(policy.infer([observation]).actions[0])
            observe_s.append(observed - started)
            command_s.append(time.perf_counter() - observed)
            deadline += period_s
            time.sleep(max(0.0, deadline - time.monotonic()))
        per_tick = {name: list(samples) for name, samples in sdk_times.items()}  # not close()'s calls
    tick_s = [a + b for a, b in zip(observe_s, command_s, strict=True)]
    where = (
        "the in-process SDK fake (no network)" if setup.adapter == "xarm_fake" else f"the arm at {config.ip}"
    )
    print(f"xArm link, {args.ticks} ticks at {config.control_rate_hz:g} Hz, {where}:")
    for name in sorted(per_tick):
        print(_row(f"sdk {name}", per_tick[name]))
    print(_row("adapter.observe()", observe_s))
    print(_row("adapter.command()", command_s))
    print(_row("observe + command (a tick)", tick_s))
    share = 100.0 * float(np.percentile(tick_s, 99)) / period_s
    print(f"  p99 of a tick's adapter time is {share:.1f} % of the {period_s * 1000:.1f} ms period")
    return 0


if __name__ == "__main__":
    sys.exit(main())
