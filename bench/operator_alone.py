"""One simulated person alone on a robosuite task (pure teleoperation: the robot idles while hands
are off), stepped with the MuJoCo adapter directly: how far the person's plan gets through the
whole person (delay, holds, deflection, noise, lag, decisions), and how long each step takes.

    MUJOCO_GL=egl .venv/bin/python bench/operator_alone.py --task cupboard_stowing \\
        --group expert --index 0 --seed 901 [--ticks 3000]

It prints the task progress every 300 ticks, the ticks spent in each step of the plan, the share
of ticks with hands on and, with ``--direct``, the same for the plan commanded directly (no
motor model, no decisions) for comparison.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig  # noqa: E402
from robot_adapters.operator_model import make_intent, sample_person  # noqa: E402
from robot_adapters.operator_model.simulated_person import SimulatedPerson  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--task", default="cupboard_stowing")
    parser.add_argument("--group", default="expert")
    parser.add_argument("--index", type=int, default=0)
    parser.add_argument("--seed", type=int, default=901)
    parser.add_argument("--ticks", type=int, default=None, help="default: the task's horizon")
    parser.add_argument("--direct", action="store_true", help="command the plan directly")
    args = parser.parse_args()
    with MujocoAdapter(MujocoConfig(task=args.task)) as adapter:
        adapter.reset(args.seed)
        person = sample_person(args.group, args.index)
        intent = make_intent(adapter, person.intent)
        operator = SimulatedPerson(intent, person, 30.0, args.seed)
        executed = np.zeros(7)
        steps: collections.Counter[int] = collections.Counter()
        hands_on = 0
        ticks = args.ticks or adapter.horizon_steps
        tick = 0
        for tick in range(ticks):
            if args.direct:
                plan = intent.plan()
                action, phase, on = np.array([*plan.twist, plan.gripper]), plan.phase, True
            else:
                human = operator.human_action(operator.step(executed))
                action = np.zeros(7) if human is None else human
                if human is None:
                    action[6] = executed[6]  # hands off: the fingers stay as they were
                assert operator.last_intent is not None
                phase, on = operator.last_intent.phase, operator.intervening
            adapter.command(action)
            executed = action
            steps[phase] += 1
            hands_on += on
            if tick % 300 == 0:
                print(f"tick {tick}: step {phase}, {adapter.progress()}")
            if adapter.progress().success:
                print(f"success at tick {tick}")
                break
        print(f"hands on {hands_on / (tick + 1):.2f} of {tick + 1} ticks; {adapter.progress()}")
        print("ticks per step:", dict(sorted(steps.items())))


if __name__ == "__main__":
    main()
