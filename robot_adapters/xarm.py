"""UFACTORY xArm adapter on ``xarm-python-sdk`` (``xarm.wrapper.XArmAPI``).

**Control mode: streaming Cartesian velocity, mode 5.** Each ``command`` sends one
``vc_set_cartesian_velocity(speeds, is_radian=True, is_tool_coord=False,
duration=command_duration_s)``. The controller keeps a velocity for at most
``command_duration_s`` (default 0.1 s, three ticks at 30 Hz), so if the loop or the network
stalls the arm stops by itself and no interpolation thread is needed (servo mode 1 would need
a thread streaming poses at >= 100 Hz and stops dead when the stream stops). ``duration``
needs firmware >= 1.8.0.

Units (checked against the SDK source, ``xarm/wrapper/xarm_api.py``): translation speeds in
**mm/s**; with ``is_radian=True`` the rotation speeds ``spd_rx, spd_ry, spd_rz`` are **rad/s**
about the base axes (an axis-angle rate in the base frame, the project's convention). A
normalised 1.0 means ``max_linear_mm_s`` and ``max_angular_rad_s``. Gripper: -1 open .. +1
closed maps linearly onto ``gripper_open_pos`` .. ``gripper_closed_pos`` (xArm Gripper units).

Safety in depth: the software clamp (:mod:`robot_adapters.safety`) on every command; the
controller's reduced mode with a TCP boundary fence (the workspace box plus
``fence_margin_m``; ``set_reduced_tcp_boundary`` + ``set_fence_mode``) and a reduced TCP speed;
the SDK's error/warn callback (its report thread) turns a controller error (and, by default, a
warning) into a fault that holds the arm and refuses commands until ``reset()``; a lost link
is a fault too, with optional automatic reconnects. ``emergency_stop`` calls the SDK's.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from robot_adapters.base import (
    ActionScaling,
    AdapterFault,
    AdapterSpec,
    Array,
    NotConnected,
    RobotAdapter,
    SentCommand,
    TaskProgress,
)
from robot_adapters.safety import GRIPPER_INDEX, SafetyLimits, clamp_command

MODE_CARTESIAN_VELOCITY = 5
MODE_POSITION = 0
MAX_REDUCED_TCP_SPEED_MM_S = 200.0  # the "reduced" speed cap this adapter allows at most
FINGER_OPEN_M = 0.0425  # xArm Gripper: 85 mm stroke, two fingers
ZERO_TWIST = [0.0] * 6


def _default_api_factory(ip: str) -> Any:
    from xarm.wrapper import XArmAPI

    return XArmAPI(ip, is_radian=True, do_not_open=True)


@dataclass(frozen=True)
class XArmConfig:
    """Configuration of :class:`XArmAdapter`. Workspace in metres, base frame."""

    ip: str
    dof: int = 7
    control_rate_hz: float = 30.0
    max_linear_mm_s: float = 100.0  # what a normalised 1.0 means
    max_angular_rad_s: float = 0.5
    command_duration_s: float = 0.1  # the arm stops this long after the last command
    reduced_max_tcp_speed_mm_s: float = MAX_REDUCED_TCP_SPEED_MM_S
    workspace_min_m: tuple[float, float, float] = (0.15, -0.35, 0.02)
    workspace_max_m: tuple[float, float, float] = (0.65, 0.35, 0.50)
    fence_margin_m: float = 0.03  # the controller's fence sits this far outside the box
    max_axis: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    has_gripper: bool = True
    gripper_open_pos: float = 850.0
    gripper_closed_pos: float = 0.0
    gripper_speed_rpm: float = 3000.0
    gripper_deadband: float = 0.02  # normalised change below which the gripper is not resent
    home_pose_mm_rad: tuple[float, ...] | None = None  # (x, y, z, roll, pitch, yaw) for reset()
    fault_on_warn: bool = True
    reconnect_attempts: int = 0  # automatic reconnects when the link drops (0: manual)
    reconnect_delay_s: float = 0.5
    n_subtasks: int = 1  # progress is labelled by staff (``label_progress``)
    api_factory: Callable[[str], Any] | None = None  # tests inject a fake XArmAPI

    def __post_init__(self) -> None:
        if not self.ip:
            raise ValueError("XArmConfig needs ip, the arm's address")
        if self.dof not in (5, 6, 7):
            raise ValueError(f"dof must be 5, 6 or 7, got {self.dof}")
        if min(self.control_rate_hz, self.max_linear_mm_s, self.max_angular_rad_s) <= 0:
            raise ValueError("control_rate_hz, max_linear_mm_s and max_angular_rad_s must be positive")
        if not 1.0 / self.control_rate_hz <= self.command_duration_s <= 1.0:
            raise ValueError(
                "command_duration_s must be at least one control tick (else the arm stutters) "
                "and at most 1 s (so it stops on its own)"
            )
        if not self.max_linear_mm_s <= self.reduced_max_tcp_speed_mm_s <= MAX_REDUCED_TCP_SPEED_MM_S:
            raise ValueError(
                f"need max_linear_mm_s <= reduced_max_tcp_speed_mm_s <= {MAX_REDUCED_TCP_SPEED_MM_S}"
            )
        if any(lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m, strict=True)):
            raise ValueError("workspace_min_m must be below workspace_max_m on every axis")
        if self.fence_margin_m < 0 or self.gripper_deadband < 0 or self.reconnect_attempts < 0:
            raise ValueError("fence_margin_m, gripper_deadband and reconnect_attempts must be >= 0")
        if self.home_pose_mm_rad is not None and len(self.home_pose_mm_rad) != 6:
            raise ValueError("home_pose_mm_rad needs (x, y, z, roll, pitch, yaw)")
        if self.n_subtasks < 1:
            raise ValueError("n_subtasks must be >= 1")


class XArmAdapter(RobotAdapter):
    """A real (or faked) xArm behind the adapter interface. Thread-safe."""

    def __init__(self, config: XArmConfig) -> None:
        self.config = config
        self.api: Any = None
        self._lock = threading.RLock()
        self._fault: str | None = None
        self._link_lost = False
        self.estopped = False
        self._gripper = -1.0
        self._gripper_sent: float | None = None
        self._progress = TaskProgress(success=False, highest_subtask=0)
        self.warnings: list[int] = []
        self._limits = SafetyLimits(
            max_axis=config.max_axis,
            workspace_min_m=config.workspace_min_m,
            workspace_max_m=config.workspace_max_m,
            step_m=config.max_linear_mm_s / 1000.0 / config.control_rate_hz,
        )

    # ------------------------------------------------------------------ interface

    @property
    def spec(self) -> AdapterSpec:
        c = self.config
        return AdapterSpec(
            name=f"xarm{c.dof}",
            scaling=ActionScaling(c.max_linear_mm_s / 1000.0, c.max_angular_rad_s, c.control_rate_hz),
            observation_shapes={
                "robot0_eef_pos": (3,),
                "robot0_eef_quat": (4,),
                "robot0_gripper_qpos": (2,),
                "robot0_joint_pos": (c.dof,),
            },
            joint_position_key="robot0_joint_pos",
            ee_position_key="robot0_eef_pos",
            n_subtasks=c.n_subtasks,
        )

    @property
    def connected(self) -> bool:
        return self.api is not None and not self._link_lost and bool(self.api.connected)

    @property
    def fault(self) -> str | None:
        return self._fault

    def connect(self) -> None:
        with self._lock:
            if self.connected:
                return
            if self.api is not None:
                self._drop_api()
            factory = self.config.api_factory or _default_api_factory
            api = factory(self.config.ip)
            try:
                api.connect()
            except Exception as exc:  # the SDK raises a bare Exception when the socket fails
                raise AdapterFault(f"cannot connect to the xArm at {self.config.ip}: {exc}") from exc
            self.api = api
            self._link_lost = False
            self._fault = None
            self._gripper_sent = None
            api.register_error_warn_changed_callback(self._on_error_warn)
            api.register_connect_changed_callback(self._on_connect_changed)
            self._setup()

    def reset(self, seed: int | None = None) -> dict[str, Array]:
        """Clear faults and the emergency stop, go to the home pose if one is set, hold."""
        with self._lock:
            api = self._require_api()
            self._ensure_link()
            api.clean_error()
            api.clean_warn()
            self._check(api.motion_enable(enable=True), "motion_enable")
            if self.config.home_pose_mm_rad is not None:
                self._check(api.set_mode(MODE_POSITION), "set_mode(0)")
                self._check(api.set_state(0), "set_state(0)")
                x, y, z, roll, pitch, yaw = self.config.home_pose_mm_rad
                code = api.set_position(x, y, z, roll, pitch, yaw, is_radian=True, wait=True)
                self._check(code, "set_position")
            self._check(api.set_mode(MODE_CARTESIAN_VELOCITY), "set_mode(5)")
            self._check(api.set_state(0), "set_state(0)")
            self._fault = None
            self.estopped = False
            self._progress = TaskProgress(success=False, highest_subtask=0)
            return self.observe()

    def observe(self) -> dict[str, Array]:
        with self._lock:
            api = self._require_api()
            code, pose = api.get_position(is_radian=True)
            self._check(code, "get_position")
            code, joints = api.get_servo_angle(is_radian=True)
            self._check(code, "get_servo_angle")
            finger = FINGER_OPEN_M * (1.0 - self._gripper) / 2.0
            if self.config.has_gripper:
                code, position = api.get_gripper_position()
                if code == 0 and position is not None:
                    c = self.config
                    span = c.gripper_open_pos - c.gripper_closed_pos
                    finger = FINGER_OPEN_M * (float(position) - c.gripper_closed_pos) / span
            return {
                "robot0_eef_pos": np.asarray(pose[:3], dtype=np.float64) / 1000.0,
                "robot0_eef_quat": rpy_to_quat(*pose[3:6]),
                "robot0_gripper_qpos": np.array([finger, -finger]),
                "robot0_joint_pos": np.asarray(joints[: self.config.dof], dtype=np.float64),
            }

    def command(self, action: Array) -> SentCommand:
        with self._lock:
            api = self._require_api()
            self._ensure_link()
            if self.estopped:
                raise AdapterFault("emergency stop is active; reset() to continue")
            if self._fault is not None:
                self._send_twist(ZERO_TWIST)
                raise AdapterFault(self._fault)
            code, pose = api.get_position(is_radian=True)
            self._check(code, "get_position")
            position_m = np.asarray(pose[:3], dtype=np.float64) / 1000.0
            sent = clamp_command(action, self._limits, position_m, hold_gripper=self._gripper)
            c = self.config
            twist = [float(v) * c.max_linear_mm_s for v in sent.action[:3]]
            twist += [float(v) * c.max_angular_rad_s for v in sent.action[3:6]]
            self._check(self._send_twist(twist), "vc_set_cartesian_velocity")
            if not sent.refused:
                self._send_gripper(float(sent.action[GRIPPER_INDEX]))
            return sent

    def hold(self) -> None:
        with self._lock:
            if self.api is not None and self.connected:
                self._send_twist(ZERO_TWIST)

    def emergency_stop(self) -> None:
        with self._lock:
            self.estopped = True
            if self.api is not None:
                self.api.emergency_stop()

    def progress(self) -> TaskProgress:
        return self._progress

    def label_progress(self, success: bool, highest_subtask: int) -> None:
        """A real scene has no task sensor: staff (or the operator page) label the episode."""
        n = self.config.n_subtasks
        if not 0 <= highest_subtask <= n:
            raise ValueError(f"highest_subtask must be in [0, {n}], got {highest_subtask}")
        self._progress = TaskProgress(success=success, highest_subtask=highest_subtask)

    def close(self) -> None:
        with self._lock:
            if self.api is not None:
                self.hold()
                self._drop_api()

    # ------------------------------------------------------------------ internals

    def _setup(self) -> None:
        api, c = self.api, self.config
        api.clean_error()
        api.clean_warn()
        self._check(api.motion_enable(enable=True), "motion_enable")
        lo = [round((v - c.fence_margin_m) * 1000.0) for v in c.workspace_min_m]
        hi = [round((v + c.fence_margin_m) * 1000.0) for v in c.workspace_max_m]
        boundary = [hi[0], lo[0], hi[1], lo[1], hi[2], lo[2]]  # the SDK's max/min order
        self._check(api.set_reduced_tcp_boundary(boundary), "set_reduced_tcp_boundary")
        fence = getattr(api, "set_fence_mode", None) or api.set_fense_mode  # older SDK spelling
        self._check(fence(True), "set_fence_mode")
        self._check(api.set_reduced_max_tcp_speed(c.reduced_max_tcp_speed_mm_s), "set_reduced_max_tcp_speed")
        self._check(api.set_reduced_mode(True), "set_reduced_mode")
        if c.has_gripper:
            self._check(api.set_gripper_mode(0), "set_gripper_mode")
            self._check(api.set_gripper_enable(True), "set_gripper_enable")
            self._check(api.set_gripper_speed(c.gripper_speed_rpm), "set_gripper_speed")
        self._check(api.set_mode(MODE_CARTESIAN_VELOCITY), "set_mode(5)")
        self._check(api.set_state(0), "set_state(0)")

    def _send_twist(self, twist: list[float]) -> Any:
        return self.api.vc_set_cartesian_velocity(
            twist, is_radian=True, is_tool_coord=False, duration=self.config.command_duration_s
        )

    def _send_gripper(self, gripper: float) -> None:
        self._gripper = gripper
        c = self.config
        if not c.has_gripper:
            return
        if self._gripper_sent is not None and abs(gripper - self._gripper_sent) < c.gripper_deadband:
            return
        target = c.gripper_open_pos + (c.gripper_closed_pos - c.gripper_open_pos) * (gripper + 1.0) / 2.0
        self._check(self.api.set_gripper_position(target, wait=False), "set_gripper_position")
        self._gripper_sent = gripper

    def _ensure_link(self) -> None:
        if self.connected:
            return
        for attempt in range(1, self.config.reconnect_attempts + 1):
            try:
                self.connect()
            except AdapterFault:
                time.sleep(self.config.reconnect_delay_s)
                continue
            raise AdapterFault(
                f"the xArm connection was lost and reconnected on attempt {attempt}; this tick was not sent"
            )
        raise AdapterFault("the xArm connection is lost; call connect() to reconnect")

    def _drop_api(self) -> None:
        try:
            self.api.disconnect()
        finally:
            self.api = None

    def _on_error_warn(self, data: dict[str, Any]) -> None:
        """The SDK's report thread: an error (or a warning) faults and holds the arm."""
        error = int(data.get("error_code", 0) or 0)
        warn = int(data.get("warn_code", 0) or 0)
        with self._lock:
            if warn:
                self.warnings.append(warn)
            if error:
                self._fault = f"xArm controller error {error}"
            elif warn and self.config.fault_on_warn:
                self._fault = f"xArm controller warning {warn}"
            else:
                return
            if self.api is not None:
                self._send_twist(ZERO_TWIST)

    def _on_connect_changed(self, data: dict[str, Any]) -> None:
        if not data.get("connected", True):
            self._link_lost = True

    def _check(self, code: Any, what: str) -> None:
        value = code[0] if isinstance(code, (list, tuple)) and code else code
        if value in (0, None):
            return
        self._fault = f"xArm {what} returned code {value}"
        if self.api is not None and what != "vc_set_cartesian_velocity":
            self._send_twist(ZERO_TWIST)
        raise AdapterFault(self._fault)

    def _require_api(self) -> Any:
        if self.api is None:
            raise NotConnected("XArmAdapter: call connect() first")
        return self.api


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> Array:
    """xArm's roll/pitch/yaw (rad, R = Rz(yaw) Ry(pitch) Rx(roll)) -> (4,) xyzw quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )
