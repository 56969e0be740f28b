"""Operator model v2 on PickPlaceCan and Door: a person's own planner does the task, unlike the
scripted expert that recorded the demos, and takes a waypoint it cannot reach as reached."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig
from robot_adapters.operator_model import make_intent, sample_person
from robot_adapters.operator_model.person import IntentParams
from robot_adapters.operator_model.task_intents import DoorIntent, PickPlaceIntent

pytest.importorskip("robosuite")


@pytest.fixture(scope="module", params=["pick_place_can", "door"])
def task(request: pytest.FixtureRequest) -> Iterator[MujocoAdapter]:
    with MujocoAdapter(MujocoConfig(task=request.param)) as adapter:
        yield adapter


def test_a_persons_own_plan_does_the_task_and_is_not_the_experts(task: MujocoAdapter) -> None:
    task.reset(102)
    person = sample_person("expert", 2)  # a person who dropped the can once in development
    intent = make_intent(task, person.intent)
    name = task.task.name
    assert isinstance(intent, PickPlaceIntent if name == "pick_place_can" else DoorIntent)
    assert intent.name == name  # not "scripted_expert:..."
    expert = make_expert(task)
    gaps, phases = [], []
    for _ in range(600):
        plan = intent.plan()
        gaps.append(float(np.linalg.norm(plan.twist[:3] - expert.act()[:3])))
        phases.append(plan.phase)
        assert np.all(np.abs(plan.twist) <= 1.0 + 1e-9) and plan.gripper in (-1.0, 1.0)
        task.command(np.array([*plan.twist, plan.gripper]))
        if task.progress().success:
            break
    assert task.progress().success
    last = 7 if name == "pick_place_can" else 4  # released and withdrawn | pulling the door open
    assert max(phases) == last and intent.phase == last
    assert np.mean(gaps) > 0.1  # its own waypoints and gains, not the demos' expert


def test_a_waypoint_the_hand_cannot_reach_counts_as_reached_once_progress_stops() -> None:
    intent = PickPlaceIntent(adapter=None, params=IntentParams(waypoint_tolerance_m=0.01))
    waypoint = np.zeros(3)
    blocked = np.array([0.0, 0.0, 0.03])  # pressed on the object 3 cm short of the waypoint
    results = [intent._reached(waypoint, blocked, 0.01) for _ in range(20)]
    assert not any(results[:14]) and all(results[15:])  # after 0.5 s at 30 Hz
    far = PickPlaceIntent(adapter=None, params=IntentParams(waypoint_tolerance_m=0.01))
    assert not any(far._reached(waypoint, np.array([0.0, 0.0, 0.2]), 0.01) for _ in range(60))
    near = PickPlaceIntent(adapter=None, params=IntentParams(waypoint_tolerance_m=0.01))
    assert near._reached(waypoint, np.array([0.0, 0.0, 0.005]), 0.01)  # inside the tolerance at once
