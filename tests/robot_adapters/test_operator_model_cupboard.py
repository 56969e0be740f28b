"""Operator model v2 on CupboardStowing: a person's own planner opens the door, stows the can and
shuts the door, unlike the scripted expert that recorded the demos; and it starts a step again
when the can or the handle gets away from the hand."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.operator_model import make_intent, sample_person
from robot_adapters.operator_model.intent import R_DOWN
from robot_adapters.operator_model.person import IntentParams

pytest.importorskip("robosuite")
# After the skip: the cupboard's geometry comes from its environment module, which imports robosuite.
from robot_adapters.operator_model.cupboard_intent import CupboardIntent, _Scene

LAST_PHASE = 20  # the door pushed shut


@pytest.fixture(scope="module")
def cupboard() -> Iterator[MujocoAdapter]:
    with MujocoAdapter(MujocoConfig(task="cupboard_stowing")) as adapter:
        yield adapter


# Two people, two cupboard yaws: 0.16 rad (seed 101) and 0.41 rad (seed 100), where the forearm
# reaching into the cupboard meets the open door.
@pytest.mark.parametrize(("group", "index", "seed"), [("expert", 3, 101), ("novice", 0, 100)])
def test_a_persons_own_plan_stows_the_can_and_is_not_the_experts(
    cupboard: MujocoAdapter, group: str, index: int, seed: int
) -> None:
    cupboard.reset(seed)
    intent = make_intent(cupboard, sample_person(group, index).intent)
    assert isinstance(intent, CupboardIntent)
    assert intent.name == "cupboard_stowing"  # not "scripted_expert:..."
    expert = make_expert(cupboard)
    gaps, phases = [], []
    for _ in range(cupboard.horizon_steps):  # within the task's own horizon (1200 ticks, 40 s)
        plan = intent.plan()
        gaps.append(float(np.linalg.norm(plan.twist[:3] - expert.act()[:3])))
        phases.append(plan.phase)
        assert np.linalg.norm(plan.twist[:3]) <= 1.0 + 1e-9 and np.linalg.norm(plan.twist[3:]) <= 1.0 + 1e-9
        assert plan.gripper in (-1.0, 1.0)
        cupboard.command(np.array([*plan.twist, plan.gripper]))
        if cupboard.progress().success and plan.phase == LAST_PHASE:
            break
    assert cupboard.progress().success
    # Every step of the plan, to the last (lining up over the handle, 0, may be passed at once).
    assert set(phases) >= set(range(1, LAST_PHASE + 1)) and intent.phase == LAST_PHASE
    assert np.mean(gaps) > 0.3  # its own waypoints and gains, not the demos' expert


def _scene(door_rad: float, hand: tuple[float, ...], width: float, can: tuple[float, ...]) -> _Scene:
    """A cupboard at its default place, not turned, with its door at ``door_rad``."""
    origin = np.array([0.1, 0.14, 0.8])
    hinge = origin + np.array([-0.105, 0.132, 0.0])
    return _Scene(np.array(hand), R_DOWN.copy(), width, np.array(can), origin, hinge, 0.0, door_rad)


def test_a_can_that_slips_out_is_grasped_again_unless_it_is_already_in() -> None:
    intent = CupboardIntent(adapter=None, params=IntentParams())
    hand = (-0.1, 0.14, 0.9)
    for can, expected in (((-0.1, -0.2, 0.84), 6), ((0.06, 0.14, 0.85), 15)):  # on the table | inside
        intent._advance(12)  # carrying it in front of the opening
        scene = _scene(1.5, hand, 0.0, can)  # the fingers shut on nothing
        intent._recover(scene, intent._waypoints(scene))
        assert intent.phase == expected


def test_a_handle_that_slips_off_is_hooked_again_unless_the_door_is_open_enough() -> None:
    intent = CupboardIntent(adapter=None, params=IntentParams())
    for door_rad, expected in ((0.5, 0), (1.3, 4)):  # hook it again | go on to the can
        intent._advance(3)  # pulling
        scene = _scene(door_rad, (-0.6, 0.0, 1.2), 0.0, (-0.1, -0.2, 0.84))  # the hand far off
        intent._recover(scene, intent._waypoints(scene))
        assert intent.phase == expected
