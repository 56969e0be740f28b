"""Visual-policy figures on this machine: chunk latency of ``cpu-visual`` and ``paper-real``, in
process and through the worker, on the CPU and on a GPU when there is one; ``cpu-visual``'s
training speed.

Run: ``.venv/bin/python bench/visual_policy.py`` (``--quick`` for fewer runs, ``--help``).

* Chunk latency: one ``infer`` (batch 1, T_o observations, 16 DDIM steps, the kNN confidence)
  p50/p99, wall clock. Weights are random (latency does not depend on their values) and the kNN
  index holds 2000 random embeddings. ``cpu-visual``: Lift's low-dim keys and two 84x84 cameras;
  ``paper-real``: the paper's real robot (14-D proprioception, 10-D actions, one external and one
  wrist camera at 128x128). "worker" is the round trip through ``blendagger worker``
  (``PolicyWorker`` + ``RemotePolicy``, msgpack over a loopback websocket). The chunk period the
  reply must beat is T_a / 30 Hz = 267 ms.
* GPU: the same on ``cuda`` when ``torch.cuda.is_available()``; otherwise it says so.
* Training: ``cpu-visual`` gradient steps per second at its batch (32), 1 torch thread, on
  synthetic episodes with two 84x84 cameras (speed does not depend on the pictures).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from policy_worker.config import KnnConfig, preset

Array = npt.NDArray[Any]
LIFT_LOW_DIM: dict[str, tuple[int, ...]] = {
    "robot0_eef_pos": (3,),
    "robot0_eef_quat": (4,),
    "robot0_gripper_qpos": (2,),
    "robot0_joint_pos": (7,),
    "object-state": (10,),
}
CASES: dict[str, tuple[dict[str, tuple[int, ...]], int]] = {  # preset -> (observation shapes, A)
    "cpu-visual": (
        {**LIFT_LOW_DIM, "agentview_image": (84, 84, 3), "robot0_eye_in_hand_image": (84, 84, 3)},
        7,
    ),
    "paper-real": ({"proprio": (14,), "external_image": (128, 128, 3), "wrist_image": (128, 128, 3)}, 10),
}


def _percentiles(samples_ms: list[float]) -> str:
    a = np.asarray(samples_ms)
    return f"p50 {np.percentile(a, 50):8.1f} ms  p99 {np.percentile(a, 99):8.1f} ms  (n={len(a)})"


def _policy(name: str, device: str) -> Any:
    """A ``LocalDiffusionPolicy`` of preset ``name`` with random weights on ``device``."""
    import dataclasses

    import torch

    from policy_worker.checkpoint import LoadedCheckpoint
    from policy_worker.dataset import resolve_layout
    from policy_worker.knn import KnnUncertainty
    from policy_worker.local_policy import LocalDiffusionPolicy
    from policy_worker.model import DiffusionPolicyModel
    from policy_worker.normalization import Normalization, RangeNormalizer

    shapes, action_dim = CASES[name]
    config = dataclasses.replace(preset(name).model, action_dim=action_dim)
    layout = resolve_layout(shapes, config)
    norm = Normalization(
        RangeNormalizer(np.zeros(layout.low_dim), np.ones(layout.low_dim)),
        RangeNormalizer(np.zeros(action_dim), np.ones(action_dim)),
    )
    torch.manual_seed(0)
    model = DiffusionPolicyModel(layout, config, norm).to(device).eval()
    dim = model.encoder.out_features
    embeddings = np.random.default_rng(0).normal(size=(2000, dim)).astype(np.float32)
    knn = KnnUncertainty.build(embeddings, np.arange(2000) // 100, KnnConfig())
    checkpoint = LoadedCheckpoint(Path("."), model, knn, layout, config, norm, f"{name}-random", name, {})
    return LocalDiffusionPolicy(checkpoint), sum(p.numel() for p in model.parameters())


def _history(shapes: dict[str, tuple[int, ...]], t_o: int, rng: np.random.Generator) -> dict[str, Array]:
    return {
        k: rng.integers(0, 256, (t_o, *s), dtype=np.uint8) if len(s) == 3 else rng.normal(size=(t_o, *s))
        for k, s in shapes.items()
    }


def _time_infer(infer: Any, obs: dict[str, Array], runs: int) -> list[float]:
    infer(obs)  # warm-up (tracing, allocator)
    infer(obs)
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        infer(obs)
        out.append((time.perf_counter() - t0) * 1000.0)
    return out


def bench_latency(runs: dict[str, int], threads: tuple[int, ...], device: str, worker: bool) -> None:
    import torch

    from policy_worker.client import RemotePolicy
    from policy_worker.worker import PolicyWorker, WorkerThread
    from policy_worker.worker_config import WorkerConfig

    rng = np.random.default_rng(0)
    for name, (shapes, _) in CASES.items():
        policy, n_params = _policy(name, device)
        obs = _history(shapes, policy.spec.obs_history, rng)
        label = f"{name:10s} ({n_params / 1e6:5.2f} M params, T_o={policy.spec.obs_history}, {device})"
        for n_threads in threads if device == "cpu" else (torch.get_num_threads(),):
            torch.set_num_threads(n_threads)
            where = f"{n_threads} thread(s)" if device == "cpu" else "GPU"
            samples = _time_infer(policy.infer_stacked, obs, runs[name])
            print(f"{label} in process, {where}: {_percentiles(samples)}")
        if worker:
            torch.set_num_threads(threads[0] if device == "cpu" else torch.get_num_threads())
            config = WorkerConfig(Path(".") / "unused", port=0, allow_unauthenticated=True, device=device)
            running = WorkerThread(PolicyWorker(config, policy=policy))
            with running, RemotePolicy(running.url, timeout_s=30.0) as remote:
                samples = _time_infer(remote.infer_stacked, obs, runs[name])
            where = f"{threads[0]} thread(s)" if device == "cpu" else "GPU"
            print(f"{label} worker round trip (loopback), {where}: {_percentiles(samples)}")


def bench_training(steps: int) -> None:
    from policy_worker.checkpoint import read_checkpoint_config
    from policy_worker.training import base_config, run_training
    from server.core.episode_format import EpisodeFooter, EpisodeHeader, EpisodeSource, TickRecord
    from server.core.episode_writer import EpisodeWriter

    shapes = CASES["cpu-visual"][0]
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        demos = Path(tmp) / "demos"
        demos.mkdir()
        for e in range(4):
            header = EpisodeHeader(
                episode_id=f"d{e}",
                source=EpisodeSource.DEMO,
                task="bench",
                mode="autonomous",
                action_dim=7,
                group_names=("xy", "z", "rpy"),
                observation_shapes=shapes,
                control_rate_hz=30.0,
                seed=e,
            )
            writer = EpisodeWriter(demos / f"d{e}.episode", header)
            for t in range(60):
                action = rng.uniform(-1, 1, 7)
                obs = {
                    k: rng.integers(0, 256, s, np.uint8) if len(s) == 3 else rng.normal(size=s)
                    for k, s in shapes.items()
                }
                writer.append(
                    TickRecord(
                        tick=t,
                        t_monotonic_s=t / 30,
                        t_wall_s=t / 30,
                        observation=obs,
                        human_action=np.zeros(7),
                        human_present=False,
                        policy_action=action,
                        policy_available=True,
                        blended_action=action,
                        executed_action=action,
                        training_target=action,
                        similarity=np.ones(3),
                        magnitude=np.zeros(3),
                        alpha_target=np.ones(3),
                        alpha=np.ones(3),
                        intervening=np.zeros(3, bool),
                        confidence=1.0,
                    )
                )
            writer.close(EpisodeFooter(n_ticks=60, ended_unix_s=0.0, reason="success", success=True))
        config = base_config(
            "cpu-visual", (demos,), Path(tmp) / "ckpt", num_steps=steps, progress=False, torch_threads=1
        )
        t0 = time.perf_counter()
        result = run_training(config)
        elapsed = time.perf_counter() - t0
        info = read_checkpoint_config(result.checkpoint)["info"]
    steps_per_s = info["samples_per_s"] / config.batch_size
    print(
        f"cpu-visual training: {steps_per_s:.2f} steps/s at batch {config.batch_size} in the loop "
        f"({steps} steps, {elapsed:.1f} s with the kNN index and checkpoint; "
        f"300 steps ~ {300 / steps_per_s / 60:.1f} min)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs")
    parser.add_argument("--skip-worker", action="store_true", help="in-process latency only")
    parser.add_argument("--train-steps", type=int, default=100, help="cpu-visual steps to time (0: skip)")
    args = parser.parse_args()
    import torch

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, load average {load}")
    print("random-initialised weights (latency does not depend on them)")
    runs = {"cpu-visual": 20 if args.quick else 100, "paper-real": 5 if args.quick else 30}
    print("== chunk latency, batch 1, 16 DDIM steps + kNN confidence, CPU ==")
    bench_latency(runs, (1, 2), "cpu", worker=not args.skip_worker)
    print("== chunk latency on a GPU ==")
    if torch.cuda.is_available():
        print(f"device: {torch.cuda.get_device_name(0)}")
        bench_latency({k: 10 * v for k, v in runs.items()}, (1,), "cuda", worker=not args.skip_worker)
    else:
        print(f"not measured: no CUDA device here (torch built with CUDA {torch.version.cuda})")
    if args.train_steps:
        print("== cpu-visual training speed, 1 torch thread ==")
        torch.set_num_threads(1)
        bench_training(args.train_steps)


if __name__ == "__main__":
    main()
