"""Operator model v2 on MuJoCo Lift: the person's own planner lifts the cube, unlike the expert."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.operator_model import LiftIntent, make_intent, sample_person
from robot_adapters.operator_model.intent import GraspYaw, funnel_point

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


def test_with_a_funnel_the_person_descends_while_still_lining_up() -> None:
    grasp = np.array([0.0, 0.0, 0.8])
    far = np.array([0.10, 0.0, 0.9])
    near = np.array([0.02, 0.0, 0.9])
    # Without a funnel: the hover height until lined up, wherever the hand is.
    assert funnel_point(far, grasp, grasp, 0.08, 0.0)[2] == pytest.approx(0.88)
    assert funnel_point(near, grasp, grasp, 0.08, 0.0)[2] == pytest.approx(0.88)
    # With a 5 cm funnel: the hover height outside it, lower the nearer the hand is lined up.
    assert funnel_point(far, grasp, grasp, 0.08, 0.05)[2] == pytest.approx(0.88)
    assert funnel_point(near, grasp, grasp, 0.08, 0.05)[2] == pytest.approx(0.8 + 0.08 * 0.4)
    lined_up = funnel_point(np.array([0.0, 0.0, 0.9]), grasp, grasp, 0.08, 0.05)
    np.testing.assert_allclose(lined_up, grasp)
    # The waypoint's horizontal position is kept (a lining-up point beside the object).
    assert funnel_point(near, np.array([0.01, 0.02]), grasp, 0.08, 0.05)[:2] == pytest.approx([0.01, 0.02])


def test_the_grasp_yaw_lets_a_turn_towards_another_equivalent_yaw_through_with_look_ahead() -> None:
    quarter = np.pi / 2
    object_yaw = np.radians(-71.7)  # equivalent grasp yaws at 18.3 and 108.3 degrees
    for lookahead_s, chosen in ((0.0, 108.3), (0.6, 18.3)):
        yaw = GraspYaw(quarter, lookahead_s, 30.0)
        wrist = np.radians(88.0)
        assert np.degrees(yaw.target(object_yaw, wrist)) == pytest.approx(108.3, abs=0.1)  # at rest
        targets = []
        for _ in range(8):  # the robot turns the wrist at 1.5 rad/s towards 18.3 degrees
            wrist -= 1.5 / 30
            targets.append(np.degrees(yaw.target(object_yaw, wrist)))
        assert targets[-1] == pytest.approx(chosen, abs=0.1)
    # Without motion the choice is the nearest yaw, whatever the look-ahead.
    still = GraspYaw(quarter, 1.0, 30.0)
    assert [round(np.degrees(still.target(object_yaw, np.radians(50.0))), 1) for _ in range(3)] == [18.3] * 3


def test_new_traits_leave_the_earlier_people_of_a_population_unchanged() -> None:
    """The traits added at the joint calibration are drawn after all others: a person keeps
    every earlier trait, so the populations of the earlier results docs are the same people."""
    from dataclasses import replace

    from robot_adapters.operator_model import GROUP_SPECS
    from robot_adapters.operator_model.population import Spread

    off = Spread(0.0, 0.0, 0.0, 0.0)
    for group, spec in GROUP_SPECS.items():
        earlier = replace(spec, approach_funnel_m=off, yaw_lookahead_s=off)  # the presets before them
        for i in range(4):
            before, after = sample_person(earlier, i), sample_person(spec, i)
            assert before.intent.approach_funnel_m == 0.0 and before.intent.yaw_lookahead_s == 0.0
            assert spec.approach_funnel_m.lo <= after.intent.approach_funnel_m <= spec.approach_funnel_m.hi
            assert spec.yaw_lookahead_s.lo <= after.intent.yaw_lookahead_s <= spec.yaw_lookahead_s.hi
            assert replace(after.intent, approach_funnel_m=0.0, yaw_lookahead_s=0.0) == before.intent, group
            assert (after.motor, after.adaptation, after.decision) == (
                before.motor,
                before.adaptation,
                before.decision,
            )
