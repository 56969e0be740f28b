"""Simulation speed: control steps per second per task, without and with cameras.

Usage: MUJOCO_GL=egl python bench/adapters_speed.py [--steps 300] [--camera agentview] [--size 84]
Random actions (seeded) through ``MujocoAdapter.command`` (safety clamp included), after a
warm-up of 20 steps; the 30 Hz real-time requirement is 30 steps/s.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.tasks import TASKS


def steps_per_second(config: MujocoConfig, steps: int) -> float:
    rng = np.random.default_rng(0)
    with MujocoAdapter(config) as adapter:
        adapter.reset(0)
        for _ in range(20):
            adapter.command(rng.uniform(-0.3, 0.3, 7))
        started = time.perf_counter()
        for _ in range(steps):
            adapter.command(rng.uniform(-0.3, 0.3, 7))
            adapter.observe()
        return steps / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--camera", default="agentview")
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    args = parser.parse_args()
    for task in args.tasks:
        plain = steps_per_second(MujocoConfig(task=task), args.steps)
        camera = MujocoConfig(
            task=task, cameras=(args.camera,), camera_height_px=args.size, camera_width_px=args.size
        )
        with_camera = steps_per_second(camera, args.steps)
        print(
            f"{task:18s} low-dim {plain:7.1f} steps/s   with {args.camera} {args.size}x{args.size} "
            f"{with_camera:7.1f} steps/s",
            flush=True,
        )


if __name__ == "__main__":
    main()
