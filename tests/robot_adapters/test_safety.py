"""The safety clamp: never sends NaN/inf or out-of-range values raw."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot_adapters.safety import SafetyLimits, clamp_command, hold_action

LIMITS = SafetyLimits(
    max_axis=(0.5, 0.5, 0.5, 1.0, 1.0, 1.0),
    workspace_min_m=(-0.5, -0.5, 0.0),
    workspace_max_m=(0.5, 0.5, 1.0),
    step_m=0.01,
    gripper_min=-1.0,
    gripper_max=0.8,
)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_is_refused_and_holds(bad: float) -> None:
    action = np.array([0.1, 0.2, bad, 0.0, 0.0, 0.0, 1.0])
    sent = clamp_command(action, LIMITS, np.zeros(3) + 0.5, hold_gripper=0.3)
    assert sent.refused and not sent.clamped
    np.testing.assert_array_equal(sent.action, hold_action(0.3))
    assert "NaN" in sent.reason


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros((7, 1)), "fast", None])
def test_wrong_shape_or_type_is_refused(bad: object) -> None:
    sent = clamp_command(bad, LIMITS)
    assert sent.refused
    assert np.all(sent.action[:6] == 0)


def test_out_of_range_is_clipped_then_speed_limited() -> None:
    sent = clamp_command(np.array([3.0, -0.2, -7.0, 2.0, -0.5, 0.0, 5.0]), LIMITS, np.array([0, 0, 0.5]))
    assert sent.clamped and not sent.refused
    np.testing.assert_allclose(sent.action, [0.5, -0.2, -0.5, 1.0, -0.5, 0.0, 0.8])
    assert {"range", "speed", "gripper"} <= set(sent.reason.split(","))


def test_in_range_passes_unchanged() -> None:
    action = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6, -1.0])
    sent = clamp_command(action, LIMITS, np.array([0.0, 0.0, 0.5]))
    assert not sent.clamped and not sent.refused and sent.reason == ""
    np.testing.assert_array_equal(sent.action, action)


def test_workspace_stops_at_the_face_and_blocks_leaving() -> None:
    # 0.002 m from the +x face: a 0.5 command (0.005 m) is shortened to 0.2 (0.002 m).
    sent = clamp_command(np.array([0.5, 0, 0, 0, 0, 0, 0]), LIMITS, np.array([0.498, 0.0, 0.5]))
    assert sent.action[0] == pytest.approx(0.2)
    assert "workspace" in sent.reason
    # Outside on -z: moving further down is zeroed, moving back up is allowed.
    down = clamp_command(np.array([0, 0, -0.3, 0, 0, 0, 0]), LIMITS, np.array([0.0, 0.0, -0.1]))
    up = clamp_command(np.array([0, 0, 0.3, 0, 0, 0, 0]), LIMITS, np.array([0.0, 0.0, -0.1]))
    assert down.action[2] == 0.0 and up.action[2] == pytest.approx(0.3)


def test_limits_validation() -> None:
    with pytest.raises(ValueError, match="max_axis"):
        SafetyLimits(max_axis=(1.0,) * 5)
    with pytest.raises(ValueError, match="below"):
        SafetyLimits(workspace_min_m=(0, 0, 1), workspace_max_m=(1, 1, 1))
    with pytest.raises(ValueError, match="gripper"):
        SafetyLimits(gripper_min=0.5, gripper_max=0.2)


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
any_float = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=200, deadline=None)
@given(
    action=st.lists(any_float, min_size=7, max_size=7),
    position=st.lists(st.floats(-2, 2), min_size=3, max_size=3),
)
def test_output_always_safe(action: list[float], position: list[float]) -> None:
    pos = np.array(position)
    sent = clamp_command(np.array(action), LIMITS, pos, hold_gripper=-1.0)
    out = sent.action
    assert out.shape == (7,) and np.isfinite(out).all()
    assert np.all(np.abs(out[:6]) <= np.array(LIMITS.max_axis) + 1e-12)
    assert LIMITS.gripper_min <= out[6] <= LIMITS.gripper_max
    # Never carries the end effector further out of the box than it is.
    nxt = pos + out[:3] * LIMITS.step_m
    lo, hi = np.array(LIMITS.workspace_min_m), np.array(LIMITS.workspace_max_m)
    outside_now = np.maximum(lo - pos, 0) + np.maximum(pos - hi, 0)
    outside_next = np.maximum(lo - nxt, 0) + np.maximum(nxt - hi, 0)
    assert np.all(outside_next <= outside_now + 1e-9)
