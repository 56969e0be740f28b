"""Operator model v2 on MuJoCo Lift: the person's own planner lifts the cube, unlike the expert."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.operator_model import LiftIntent, make_intent, sample_person

pytest.importorskip("robosuite")


@pytest.fixture(scope="module")
def lift() -> Iterator[MujocoAdapter]:
    with MujocoAdapter(MujocoConfig(task="lift")) as adapter:
        yield adapter


def test_a_persons_own_plan_lifts_the_cube_and_is_not_the_experts(lift: MujocoAdapter) -> None:
    lift.reset(11)
    person = sample_person("expert", 1)
    intent = make_intent(lift, person.intent)
    assert isinstance(intent, LiftIntent)
    expert = make_expert(lift)
    gaps = []
    for _ in range(300):
        plan = intent.plan()
        gaps.append(float(np.linalg.norm(plan.twist[:3] - expert.act()[:3])))
        lift.command(np.array([*plan.twist, plan.gripper]))
        if lift.progress().success:
            break
    assert lift.progress().success
    assert intent.phase == 4  # lined up, over, descended, closed, lifting
    assert np.mean(gaps) > 0.1  # its own waypoints and gains, not the demos' expert
