"""The read-only probe of an xArm (``stations check``) and the hold-still policy of a real arm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_adapters import AdapterFault
from robot_adapters.hold_still_policy import HoldStillPolicy
from robot_adapters.xarm import XArmAdapter, XArmConfig
from robot_adapters.xarm_sdk_fake import FakeArmFactory, FakeXArmAPI
from robot_adapters.xarm_state import FINGER_OPEN_M, READ_ONLY_CALLS, probe_arm

# Calls that change the arm's situation: the probe must make none of them.
CHANGING_CALLS = {
    "motion_enable",
    "set_mode",
    "set_state",
    "clean_error",
    "clean_warn",
    "emergency_stop",
    "vc_set_cartesian_velocity",
    "set_position",
    "set_reduced_tcp_boundary",
    "set_fence_mode",
    "set_reduced_max_tcp_speed",
    "set_reduced_mode",
    "set_gripper_mode",
    "set_gripper_enable",
    "set_gripper_speed",
    "set_gripper_position",
}


def _probe(**fake: object) -> tuple[object, FakeXArmAPI]:
    factory = FakeArmFactory(is_radian=True, **fake)
    config = XArmConfig(ip="192.168.1.210", dof=int(fake.get("dof", 7)), api_factory=factory)  # type: ignore[call-overload]
    return probe_arm(config), factory.api


def test_probe_reads_one_observation_and_moves_nothing() -> None:
    probe, api = _probe(pose_mm_rad=(400.0, 0.0, 250.0, math.pi, 0.0, 0.0))
    names = set(api.call_names())
    assert names <= READ_ONLY_CALLS and not names & CHANGING_CALLS, names
    assert api.call_names()[0] == "connect" and api.call_names()[-1] == "disconnect"
    assert not api.motion_enabled and api.state == 4 and not api.arm.fence_on  # as found
    obs = probe.observation  # type: ignore[attr-defined]
    np.testing.assert_allclose(obs["robot0_eef_pos"], [0.4, 0.0, 0.25])
    assert obs["robot0_joint_pos"].shape == (7,)
    np.testing.assert_allclose(obs["robot0_gripper_qpos"], [FINGER_OPEN_M, -FINGER_OPEN_M])
    assert probe.fence_to_set_mm == (680, 120, 380, -380, 530, -10)  # type: ignore[attr-defined]
    assert not probe.safety_now.fence_on and probe.problems == ()  # type: ignore[attr-defined]


def test_probe_names_what_would_stop_a_station() -> None:
    config = XArmConfig(
        ip="192.168.1.210", dof=7, api_factory=FakeArmFactory(dof=6, pose_mm_rad=(900.0, 0, 250, 0, 0, 0))
    )
    problems = probe_arm(config).problems
    assert any("has 6 joints but xarm.dof is 7" in p for p in problems)
    assert any("outside the fence" in p for p in problems)


def test_probe_reports_a_controller_error_without_clearing_it() -> None:
    factory = FakeArmFactory()
    config = XArmConfig(ip="192.168.1.210", api_factory=factory)
    api = factory("192.168.1.210")
    api.connect()
    api.raise_error(22)
    api.disconnect()
    probe = probe_arm(config)
    assert probe.error_code == 22 and any("error 22" in n for n in probe.notes)
    assert api.error_code == 22  # still set: the probe cleared nothing


def test_probe_of_an_unreachable_arm_is_one_fault() -> None:
    config = XArmConfig(ip="192.168.1.211", api_factory=FakeArmFactory(connect_ok=False))
    with pytest.raises(
        AdapterFault, match=r"^cannot connect to the xArm at 192\.168\.1\.211: connect socket failed$"
    ):
        probe_arm(config)


def test_hold_still_policy_keeps_the_gripper_where_it_is() -> None:
    adapter = XArmAdapter(XArmConfig(ip="10.0.0.7", api_factory=FakeArmFactory(is_radian=True)))
    policy = HoldStillPolicy(adapter.spec.observation_shapes, FINGER_OPEN_M)
    with adapter:
        adapter.reset()
        chunk = policy.infer([adapter.observe()])
        assert chunk.actions.shape == (policy.spec.horizon, 7) and policy.spec.horizon > 1
        np.testing.assert_allclose(
            chunk.actions, [[0, 0, 0, 0, 0, 0, -1.0]] * policy.spec.horizon
        )  # stays open
        adapter.command(np.array([0, 0, 0, 0, 0, 0, 0.0]))  # half closed
        np.testing.assert_allclose(policy.infer([adapter.observe()]).actions[:, 6], 0.0, atol=1e-12)
    assert chunk.confidence == 0.0 and policy.confidence({}) == 0.0
    assert policy.spec.observation_shapes == adapter.spec.observation_shapes
    with pytest.raises(ValueError, match="finger_open_m"):
        HoldStillPolicy({}, 0.0)
