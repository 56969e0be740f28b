"""The safety clamp: a pure function from a requested command to what may be sent.

Every adapter calls :func:`clamp_command` before it sends anything. Rules, in order:

1. A request that is not a finite ``(7,)`` vector is **refused**: the robot holds (zero
   velocity, the gripper keeps its last command).
2. Every entry is clipped to [-1, 1].
3. Per-axis speed limits: ``|a_i| <= max_axis[i]`` for the six motion axes.
4. Workspace box: a translation component that would carry the end effector past a face of the
   box within one tick is shortened to reach the face (and zeroed outside it, if it points out).
5. The gripper is clipped to ``[gripper_min, gripper_max]``.

No clock, no I/O, no globals (like :mod:`server.core.arbitration`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_adapters.base import ACTION_DIM, SentCommand

FloatArray = npt.NDArray[np.float64]
GRIPPER_INDEX = 6


@dataclass(frozen=True)
class SafetyLimits:
    """Limits applied to a normalised command.

    ``max_axis`` are fractions of full scale for ``[x, y, z, roll, pitch, yaw]``;
    ``workspace_min_m``/``workspace_max_m`` bound the end-effector position (world frame, m);
    ``step_m`` is how far a 1.0 translation command moves the end effector in one tick
    (``max_linear_m_s / control_rate_hz``), used to stop at the box face instead of past it.
    """

    max_axis: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    workspace_min_m: tuple[float, float, float] = (-10.0, -10.0, -10.0)
    workspace_max_m: tuple[float, float, float] = (10.0, 10.0, 10.0)
    step_m: float = 0.0
    gripper_min: float = -1.0
    gripper_max: float = 1.0

    def __post_init__(self) -> None:
        if len(self.max_axis) != ACTION_DIM - 1:
            raise ValueError(f"max_axis needs {ACTION_DIM - 1} values, got {len(self.max_axis)}")
        if any(not 0.0 <= m <= 1.0 for m in self.max_axis):
            raise ValueError(f"max_axis values must be in [0, 1], got {self.max_axis}")
        if len(self.workspace_min_m) != 3 or len(self.workspace_max_m) != 3:
            raise ValueError("workspace bounds need 3 values each")
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ValueError(
                f"workspace_min_m {self.workspace_min_m} must be below workspace_max_m "
                f"{self.workspace_max_m} on every axis"
            )
        if not np.isfinite(self.step_m) or self.step_m < 0:
            raise ValueError(f"step_m must be finite and >= 0, got {self.step_m}")
        if not -1.0 <= self.gripper_min <= self.gripper_max <= 1.0:
            raise ValueError("need -1 <= gripper_min <= gripper_max <= 1")


def hold_action(gripper: float) -> FloatArray:
    """The command that holds the robot: zero velocity, gripper as given."""
    action = np.zeros(ACTION_DIM)
    action[GRIPPER_INDEX] = gripper
    return action


def clamp_command(
    action: Any,
    limits: SafetyLimits,
    ee_position_m: FloatArray | None = None,
    hold_gripper: float = -1.0,
) -> SentCommand:
    """Apply the safety rules to ``action`` and return what may be sent.

    Args:
        action: the requested command, normally a (7,) array in [-1, 1].
        limits: the limits to apply.
        ee_position_m: (3,) the current end-effector position in metres, for the workspace box;
            ``None`` skips the box rule.
        hold_gripper: the gripper command to keep when the request is refused.
    """
    try:
        requested = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        return SentCommand(hold_action(hold_gripper), clamped=False, refused=True, reason="not numeric")
    if requested.shape != (ACTION_DIM,):
        return SentCommand(
            hold_action(hold_gripper),
            clamped=False,
            refused=True,
            reason=f"shape {requested.shape} != ({ACTION_DIM},)",
        )
    if not np.isfinite(requested).all():
        return SentCommand(hold_action(hold_gripper), clamped=False, refused=True, reason="NaN or inf")

    reasons: list[str] = []
    out = np.clip(requested, -1.0, 1.0)
    if not np.array_equal(out, requested):
        reasons.append("range")
    max_axis = np.asarray(limits.max_axis)  # (6,)
    motion = np.clip(out[:GRIPPER_INDEX], -max_axis, max_axis)
    if not np.array_equal(motion, out[:GRIPPER_INDEX]):
        reasons.append("speed")
    out[:GRIPPER_INDEX] = motion
    if ee_position_m is not None:
        boxed = _workspace_clamp(out[:3], np.asarray(ee_position_m, dtype=np.float64), limits)
        if not np.array_equal(boxed, out[:3]):
            reasons.append("workspace")
        out[:3] = boxed
    gripper = float(np.clip(out[GRIPPER_INDEX], limits.gripper_min, limits.gripper_max))
    if gripper != out[GRIPPER_INDEX]:
        reasons.append("gripper")
    out[GRIPPER_INDEX] = gripper
    return SentCommand(out, clamped=bool(reasons), refused=False, reason=",".join(reasons))


def _workspace_clamp(velocity: FloatArray, position_m: FloatArray, limits: SafetyLimits) -> FloatArray:
    lo = np.asarray(limits.workspace_min_m)
    hi = np.asarray(limits.workspace_max_m)
    out = velocity.copy()  # (3,)
    for i in range(3):
        if out[i] > 0:
            room = hi[i] - position_m[i]
            if room <= 0:
                out[i] = 0.0
            elif limits.step_m > 0:
                out[i] = min(out[i], room / limits.step_m)
        elif out[i] < 0:
            room = position_m[i] - lo[i]
            if room <= 0:
                out[i] = 0.0
            elif limits.step_m > 0:
                out[i] = max(out[i], -room / limits.step_m)
    return out
