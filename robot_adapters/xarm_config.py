"""Configuration of the xArm adapter: one frozen dataclass, validated on construction.

Everything a station file's ``[xarm]`` table may say: the controller's address, the arm's DoF
(6: the paper's xArm6; 7: xArm7; the xArm5 is refused), the speed caps (linear in mm/s,
angular in rad/s), the workspace box in metres and the controller fence derived from it, the
gripper (present or not, its range and speed), reconnects and the home pose. Messages of the
``ValueError`` raised here start with the field's name, so a station file's refusal names
its key (``xarm.dof: ...``).
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

MODE_POSITION: Final = 0
MODE_CARTESIAN_VELOCITY: Final = 5
SUPPORTED_DOF: Final = (6, 7)
MAX_REDUCED_TCP_SPEED_MM_S: Final = 200.0  # the "reduced" TCP speed this adapter allows at most
MAX_ANGULAR_RAD_S: Final = 1.0  # rotation cap this adapter allows at most (57 deg/s)
WORKSPACE_LIMIT_M: Final = 1.5  # no xArm reaches further: a larger value is a unit mistake
MAX_FENCE_MARGIN_M: Final = 0.10
GRIPPER_POS_RANGE: Final = (-10.0, 850.0)  # xArm Gripper position units (850: fully open)
GRIPPER_SPEED_RANGE_RPM: Final = (1.0, 5000.0)
MAX_RECONNECT_ATTEMPTS: Final = 10


def _finite_positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class XArmConfig:
    """Configuration of :class:`~robot_adapters.xarm.XArmAdapter`. Workspace in metres, base frame."""

    ip: str
    """IPv4 address of the arm's control box (the SDK reads any other string as a serial port)."""
    dof: int = 7
    """Joints of the arm: 6 (xArm6, the paper's arm) or 7 (xArm7); the xArm5 is not supported."""
    control_rate_hz: float = 30.0
    """Commands per second; must match the loop's rate [Hz]."""
    max_linear_mm_s: float = 100.0
    """TCP speed of a normalised 1.0, and the cap on the translation speed's norm [mm/s]."""
    max_angular_rad_s: float = 0.5
    """Rotation rate of a normalised 1.0, and the cap on the rotation rate's norm [rad/s]."""
    command_duration_s: float = 0.1
    """The controller keeps each velocity at most this long, so the arm stops on its own [s]."""
    reduced_max_tcp_speed_mm_s: float = MAX_REDUCED_TCP_SPEED_MM_S
    """TCP speed cap of the controller's reduced mode, the backstop of max_linear_mm_s [mm/s]."""
    workspace_min_m: tuple[float, float, float] = (0.15, -0.35, 0.02)
    """Lower corner of the TCP's box, base frame [m]; commands stop at its faces."""
    workspace_max_m: tuple[float, float, float] = (0.65, 0.35, 0.50)
    """Upper corner of the TCP's box, base frame [m]."""
    fence_margin_m: float = 0.03
    """The controller's fence (safety boundary) sits this far outside the box [m]."""
    max_axis: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    """Per-axis bound of a normalised command (x, y, z, roll, pitch, yaw), each in [0, 1]."""
    has_gripper: bool = True
    """An xArm Gripper is mounted (false: gripper commands are recorded but not sent)."""
    gripper_open_pos: float = 850.0
    """Gripper position when open (xArm Gripper units, -10..850)."""
    gripper_closed_pos: float = 0.0
    """Gripper position when closed (xArm Gripper units, -10..850)."""
    gripper_speed_rpm: float = 3000.0
    """Gripper speed [r/min], 1..5000."""
    gripper_deadband: float = 0.02
    """Normalised gripper change below which the gripper command is not resent, in [0, 1)."""
    home_pose_mm_rad: tuple[float, ...] | None = None
    """(x, y, z [mm], roll, pitch, yaw [rad]) reset() moves to in position mode; inside the box."""
    fault_on_warn: bool = True
    """Treat a controller warning as a fault (hold the arm)."""
    reconnect_attempts: int = 0
    """Automatic reconnects when the link drops mid-run, 0..10 (reset() always tries once)."""
    reconnect_delay_s: float = 0.5
    """Wait between reconnect attempts [s]."""
    n_subtasks: int = 1
    """Subtasks staff label an episode with (a real scene has no task sensor)."""
    api_factory: Callable[[str], Any] | None = None
    """Builds the SDK object from ip (tests and adapter = xarm_fake inject the SDK fake)."""

    def __post_init__(self) -> None:  # noqa: PLR0912 - one check per field
        if self.ip != "localhost":
            try:
                ipaddress.IPv4Address(self.ip)
            except ValueError:
                raise ValueError(
                    f"ip must be the control box's IPv4 address such as 192.168.1.210 (the SDK reads "
                    f"anything else as a serial port), got {self.ip!r}"
                ) from None
        if self.dof == 5:
            raise ValueError(
                "dof 5 (xArm5) is not supported: it cannot follow the 6-D Cartesian commands "
                "(roll, pitch and yaw) operators and policies send; use 6 (xArm6) or 7 (xArm7)"
            )
        if self.dof not in SUPPORTED_DOF:
            raise ValueError(f"dof must be 6 (xArm6) or 7 (xArm7), got {self.dof}")
        _finite_positive("control_rate_hz", self.control_rate_hz)
        _finite_positive("max_linear_mm_s", self.max_linear_mm_s)
        _finite_positive("max_angular_rad_s", self.max_angular_rad_s)
        if self.max_angular_rad_s > MAX_ANGULAR_RAD_S:
            raise ValueError(
                f"max_angular_rad_s must be <= {MAX_ANGULAR_RAD_S}, got {self.max_angular_rad_s}"
            )
        if not (
            math.isfinite(self.command_duration_s)
            and 1.0 / self.control_rate_hz <= self.command_duration_s <= 1.0
        ):
            raise ValueError(
                "command_duration_s must be at least one control tick (else the arm stutters) "
                f"and at most 1 s (so it stops on its own), got {self.command_duration_s}"
            )
        if not self.max_linear_mm_s <= self.reduced_max_tcp_speed_mm_s <= MAX_REDUCED_TCP_SPEED_MM_S:
            raise ValueError(
                f"reduced_max_tcp_speed_mm_s must be in [max_linear_mm_s = {self.max_linear_mm_s}, "
                f"{MAX_REDUCED_TCP_SPEED_MM_S}], got {self.reduced_max_tcp_speed_mm_s}"
            )
        self._check_box()
        if not (math.isfinite(self.fence_margin_m) and 0.0 <= self.fence_margin_m <= MAX_FENCE_MARGIN_M):
            raise ValueError(
                f"fence_margin_m must be in [0, {MAX_FENCE_MARGIN_M}] m, got {self.fence_margin_m}"
            )
        if len(self.max_axis) != 6 or not all(0.0 <= v <= 1.0 for v in self.max_axis):
            raise ValueError(
                f"max_axis needs 6 values in [0, 1] (x, y, z, roll, pitch, yaw), got {self.max_axis}"
            )
        self._check_gripper()
        if self.home_pose_mm_rad is not None:
            self._check_home()
        if not 0 <= self.reconnect_attempts <= MAX_RECONNECT_ATTEMPTS:
            raise ValueError(
                f"reconnect_attempts must be in [0, {MAX_RECONNECT_ATTEMPTS}], got {self.reconnect_attempts}"
            )
        if not (math.isfinite(self.reconnect_delay_s) and self.reconnect_delay_s >= 0):
            raise ValueError(f"reconnect_delay_s must be finite and >= 0, got {self.reconnect_delay_s}")
        if self.n_subtasks < 1:
            raise ValueError(f"n_subtasks must be >= 1, got {self.n_subtasks}")

    def _check_box(self) -> None:
        for name in ("workspace_min_m", "workspace_max_m"):
            corner = getattr(self, name)
            if len(corner) != 3 or not all(math.isfinite(v) and abs(v) <= WORKSPACE_LIMIT_M for v in corner):
                raise ValueError(
                    f"{name} needs 3 finite values within +-{WORKSPACE_LIMIT_M} m (metres, not "
                    f"millimetres), got {corner}"
                )
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ValueError(
                f"workspace_min_m {self.workspace_min_m} must be below workspace_max_m "
                f"{self.workspace_max_m} on every axis"
            )

    def _check_gripper(self) -> None:
        lo, hi = GRIPPER_POS_RANGE
        for name in ("gripper_open_pos", "gripper_closed_pos"):
            value = getattr(self, name)
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] (xArm Gripper units), got {value}")
        if self.gripper_open_pos == self.gripper_closed_pos:
            raise ValueError("gripper_open_pos must differ from gripper_closed_pos")
        slow, fast = GRIPPER_SPEED_RANGE_RPM
        if not (math.isfinite(self.gripper_speed_rpm) and slow <= self.gripper_speed_rpm <= fast):
            raise ValueError(
                f"gripper_speed_rpm must be in [{slow:g}, {fast:g}], got {self.gripper_speed_rpm}"
            )
        if not 0.0 <= self.gripper_deadband < 1.0:
            raise ValueError(f"gripper_deadband must be in [0, 1), got {self.gripper_deadband}")

    def _check_home(self) -> None:
        home = self.home_pose_mm_rad
        assert home is not None
        if len(home) != 6 or not all(math.isfinite(v) for v in home):
            raise ValueError(
                f"home_pose_mm_rad needs 6 finite values (x, y, z, roll, pitch, yaw), got {home}"
            )
        inside = all(
            lo <= v / 1000.0 <= hi
            for v, lo, hi in zip(home[:3], self.workspace_min_m, self.workspace_max_m, strict=True)
        )
        if not inside:
            raise ValueError(f"home_pose_mm_rad {home[:3]} mm must lie inside the workspace box (metres)")

    @property
    def fence_boundary_mm(self) -> list[int]:
        """The controller fence: the box plus ``fence_margin_m``, in the SDK's order
        ``[x_max, x_min, y_max, y_min, z_max, z_min]`` [mm]."""
        lo = [round((v - self.fence_margin_m) * 1000.0) for v in self.workspace_min_m]
        hi = [round((v + self.fence_margin_m) * 1000.0) for v in self.workspace_max_m]
        return [hi[0], lo[0], hi[1], lo[1], hi[2], lo[2]]

    @property
    def step_m(self) -> float:
        """How far a normalised translation of 1.0 moves the TCP in one tick [m]."""
        return self.max_linear_mm_s / 1000.0 / self.control_rate_hz
