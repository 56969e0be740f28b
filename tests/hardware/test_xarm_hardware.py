"""Hardware tests of a real xArm, in the order of ``docs/robot-bringup.md``:

1. connect and read (moves nothing, changes nothing);
2. the fence and the reduced TCP speed are set on connect and read back from the controller;
3. a small motion at reduced speed inside the box (20 mm up at 20 % of max_linear_mm_s) and back;
4. the software emergency stop stops a moving arm, refuses commands, and reset() recovers.

The control box's e-stop button is tested by hand (a person presses it; see the bring-up
checklist). Run with ``pytest -m hardware --station FILE``, one person at the e-stop button,
the workspace clear, the TCP at least ``CLEARANCE_M`` inside the box.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from robot_adapters import AdapterFault
from robot_adapters.xarm import XArmAdapter
from robot_adapters.xarm_config import XArmConfig
from robot_adapters.xarm_state import probe_arm

pytestmark = pytest.mark.hardware

SPEED_FRACTION = 0.2  # of max_linear_mm_s: the first motion is slow
LIFT_S = 1.0  # 20 mm at 0.2 x 100 mm/s
CLEARANCE_M = 0.03  # the TCP must start this far inside the box (below its top) for the motion test


def _stream(adapter: XArmAdapter, action: np.ndarray, duration_s: float) -> None:
    """Send ``action`` at the arm's control rate for ``duration_s``, then hold."""
    period_s = 1.0 / adapter.config.control_rate_hz
    deadline = time.monotonic()
    end = deadline + duration_s
    while deadline < end:
        adapter.command(action)
        deadline += period_s
        time.sleep(max(0.0, deadline - time.monotonic()))
    adapter.hold()


def _lift(fraction: float) -> np.ndarray:
    action = np.zeros(7)
    action[2] = fraction
    action[6] = -1.0
    return action


def _settle(adapter: XArmAdapter) -> np.ndarray:
    time.sleep(adapter.config.command_duration_s + 0.3)  # the last velocity expires, the arm stops
    return adapter.observe()["robot0_eef_pos"]


def _require_clearance(config: XArmConfig, tcp_m: np.ndarray) -> None:
    lo, hi = np.asarray(config.workspace_min_m), np.asarray(config.workspace_max_m)
    if np.any(tcp_m < lo) or np.any(tcp_m > hi - [0, 0, CLEARANCE_M]):
        pytest.skip(
            f"the TCP {np.round(tcp_m, 3)} m must be inside the box and {CLEARANCE_M * 1000:.0f} mm below "
            "its top: jog the arm there first (pendant or UFactory Studio)"
        )


def test_connect_and_read_moves_nothing(arm_config: XArmConfig) -> None:
    probe = probe_arm(arm_config)
    assert probe.problems == (), "; ".join(probe.problems)
    assert probe.axis == arm_config.dof
    obs = probe.observation
    assert obs["robot0_joint_pos"].shape == (arm_config.dof,)
    assert all(np.isfinite(v).all() for v in obs.values())
    assert np.linalg.norm(obs["robot0_eef_quat"]) == pytest.approx(1.0, abs=1e-6)


def test_fence_and_reduced_speed_are_set_and_read_back(arm_config: XArmConfig) -> None:
    with XArmAdapter(arm_config) as adapter:
        safety = adapter.controller_safety()
        assert list(safety.boundary_mm) == arm_config.fence_boundary_mm
        assert safety.reduced_mode_on
        assert safety.max_tcp_speed_mm_s == pytest.approx(arm_config.reduced_max_tcp_speed_mm_s, abs=0.5)
        if safety.fence_on is not None:  # firmware >= 1.2.11 reports it
            assert safety.fence_on
        assert adapter.fault is None


def test_small_motion_at_reduced_speed_inside_the_fence_and_back(arm_config: XArmConfig) -> None:
    with XArmAdapter(arm_config) as adapter:
        start = adapter.reset()
        start_m, start_quat = start["robot0_eef_pos"], start["robot0_eef_quat"]
        _require_clearance(arm_config, start_m)
        expected_m = SPEED_FRACTION * arm_config.max_linear_mm_s / 1000.0 * LIFT_S
        _stream(adapter, _lift(SPEED_FRACTION), LIFT_S)
        top_m = _settle(adapter)
        assert top_m[2] - start_m[2] == pytest.approx(expected_m, abs=0.006)
        np.testing.assert_allclose(top_m[:2], start_m[:2], atol=0.003)
        _stream(adapter, _lift(-SPEED_FRACTION), LIFT_S)
        back = adapter.observe()
        np.testing.assert_allclose(_settle(adapter), start_m, atol=0.004)
        assert abs(float(np.dot(back["robot0_eef_quat"], start_quat))) == pytest.approx(1.0, abs=1e-3)
        assert adapter.fault is None


def test_emergency_stop_stops_refuses_and_reset_recovers(arm_config: XArmConfig) -> None:
    with XArmAdapter(arm_config) as adapter:
        start_m = adapter.reset()["robot0_eef_pos"]
        _require_clearance(arm_config, start_m)
        period_s = 1.0 / arm_config.control_rate_hz
        for _ in range(round(0.3 / period_s)):  # moving up at reduced speed
            adapter.command(_lift(SPEED_FRACTION))
            time.sleep(period_s)
        adapter.emergency_stop()
        stopped_m = adapter.observe()["robot0_eef_pos"]
        time.sleep(0.5)
        after_m = adapter.observe()["robot0_eef_pos"]
        assert np.linalg.norm(after_m - stopped_m) < 0.003  # it stopped (deceleration only)
        with pytest.raises(AdapterFault, match="emergency stop"):
            adapter.command(_lift(SPEED_FRACTION))
        adapter.reset()
        assert adapter.fault is None and not adapter.estopped
        _stream(adapter, _lift(-SPEED_FRACTION), 0.3)  # back down the way it came
        _settle(adapter)
