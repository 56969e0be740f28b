"""Scripted-expert success rates over seeded starts, per task.

Usage: MUJOCO_GL=egl python bench/adapters_experts.py [--seeds 20] [--first-seed 1000] [--tasks lift door]
Prints one line per task: successes / seeds, mean highest subtask, mean episode length.
"""

from __future__ import annotations

import argparse
import time

from robot_adapters.demos import run_expert_episode
from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.tasks import TASKS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    parser.add_argument("--robots", default="Panda")
    args = parser.parse_args()
    for task in args.tasks:
        started = time.monotonic()
        with MujocoAdapter(MujocoConfig(task=task, robots=args.robots)) as adapter:
            expert = make_expert(adapter)
            results = [
                run_expert_episode(adapter, expert, seed)
                for seed in range(args.first_seed, args.first_seed + args.seeds)
            ]
        wins = sum(r.success for r in results)
        subtasks = sum(r.highest_subtask for r in results) / len(results)
        steps = sum(len(r.ticks) for r in results) / len(results)
        failed = [r.seed for r in results if not r.success]
        print(
            f"{task:18s} success {wins}/{len(results)} = {100 * wins / len(results):5.1f}%  "
            f"mean highest subtask {subtasks:.2f}/{adapter.spec.n_subtasks}  mean steps {steps:6.1f}  "
            f"wall {time.monotonic() - started:6.1f} s  failed seeds {failed}",
            flush=True,
        )


if __name__ == "__main__":
    main()
