"""UFACTORY xArm adapter on ``xarm-python-sdk`` (``xarm.wrapper.XArmAPI``).

**Control mode: streaming Cartesian velocity, mode 5.** Each ``command`` sends one
``vc_set_cartesian_velocity(speeds, is_radian=True, is_tool_coord=False,
duration=command_duration_s)``. The controller keeps a velocity for at most
``command_duration_s`` (default 0.1 s, three ticks at 30 Hz), so if the loop or the network
stalls the arm stops by itself and no interpolation thread is needed (servo mode 1,
``set_servo_cartesian``, would need a thread streaming poses at >= 100 Hz and stops dead when
the stream stops). ``duration`` needs firmware >= 1.8.0.

Units (checked against the SDK source, ``xarm/x3/xarm.py``): translation speeds in **mm/s**;
with ``is_radian=True`` the rotation speeds ``spd_rx, spd_ry, spd_rz`` are **rad/s** about the
base axes (an axis-angle rate in the base frame, the project's convention). A normalised 1.0
means ``max_linear_mm_s`` and ``max_angular_rad_s``, and these are also caps on the *norm* of
the translation and of the rotation rate (:func:`cap_speed_norms`: a diagonal command is
scaled down, not 1.7 times faster). Gripper: -1 open .. +1 closed maps linearly onto
``gripper_open_pos`` .. ``gripper_closed_pos`` (xArm Gripper units).

Safety in depth: the software clamp (:mod:`robot_adapters.safety`: range, per-axis caps, the
workspace box) and the norm caps on every command; the controller's reduced mode with a TCP
boundary fence (the box plus ``fence_margin_m``; ``set_reduced_tcp_boundary`` +
``set_fence_mode``) and a reduced TCP speed; the SDK's error/warn callback (its report thread)
turns a controller error (and, by default, a warning) into a fault that holds the arm and
refuses commands until ``reset()``; a lost link is a fault too (automatic reconnects with
``reconnect_attempts``, and ``reset()`` always tries once). ``emergency_stop`` calls the SDK's
(``set_state(4)``; the SDK's docstring says it re-enables, its code since 1.5 does not, and
this adapter refuses commands on its own flag either way); the controller's e-stop button is
controller error 1, which ``reset()`` refuses to pass while it is pushed in.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Final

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
from robot_adapters.xarm_config import MODE_CARTESIAN_VELOCITY, MODE_POSITION, XArmConfig
from robot_adapters.xarm_state import (
    SDK_UNCLEARED_ERROR,
    SDK_UNCLEARED_WARNING,
    ControllerSafety,
    describe_code,
    open_api,
    read_controller_safety,
    read_observation,
    rpy_to_quat,
    sdk_code,
)

__all__ = ["XArmAdapter", "XArmConfig", "cap_speed_norms", "rpy_to_quat"]

log = logging.getLogger(__name__)
ZERO_TWIST: Final = [0.0] * 6


def cap_speed_norms(sent: SentCommand) -> SentCommand:
    """``sent`` with its translation and its rotation each scaled to a norm of at most 1.0."""
    if sent.refused:
        return sent
    action = sent.action.copy()  # (7,)
    capped = False
    for part in (slice(0, 3), slice(3, 6)):
        norm = float(np.linalg.norm(action[part]))
        if norm > 1.0:
            action[part] /= norm
            capped = True
    if not capped:
        return sent
    reasons = [r for r in sent.reason.split(",") if r]
    reason = ",".join([*reasons, "speed"] if "speed" not in reasons else reasons)
    return SentCommand(action, clamped=True, refused=False, reason=reason)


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
            step_m=config.step_m,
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
        """Open the link and configure the arm: fence, reduced mode, gripper, velocity mode.

        A failed attempt leaves the adapter as it was (a lost link stays a lost link).
        """
        with self._lock:
            if self.connected:
                return
            api = open_api(self.config)
            try:
                api.connect()
            except Exception as exc:  # the SDK raises a bare Exception when the socket fails
                raise AdapterFault(f"cannot connect to the xArm at {self.config.ip}: {exc}") from exc
            if not api.connected:
                raise AdapterFault(f"cannot connect to the xArm at {self.config.ip}: no link after connect()")
            if int(api.axis) != self.config.dof:
                api.disconnect()
                raise AdapterFault(
                    f"the xArm at {self.config.ip} has {api.axis} joints but xarm.dof is "
                    f"{self.config.dof}; set xarm.dof = {api.axis}"
                )
            if self.api is not None:
                self._drop_api(keep=api)
            self.api = api
            self._link_lost = False
            self._fault = None
            self._gripper_sent = None
            api.register_error_warn_changed_callback(self._on_error_warn)
            api.register_connect_changed_callback(self._on_connect_changed)
            self._setup()

    def reset(self, seed: int | None = None) -> dict[str, Array]:
        """Reconnect if the link was lost, clear faults and the emergency stop, go home, hold.

        Refuses (:class:`AdapterFault`) while the controller keeps an error after
        ``clean_error`` (the e-stop button still pushed in, for one).
        """
        with self._lock:
            api = self._require_api()
            if not self.connected:
                self._reconnect(max(1, self.config.reconnect_attempts))
                api = self.api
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
            code, codes = api.get_err_warn_code()
            self._check(code, "get_err_warn_code")
            error = int(codes[0])
            if error:
                self._fault = (
                    f"xArm controller error {describe_code('error', error)} persists after clean_error"
                )
                raise AdapterFault(f"{self._fault}; remove its cause (release the e-stop button), then retry")
            self._fault = None
            self.estopped = False
            self._progress = TaskProgress(success=False, highest_subtask=0)
            return self.observe()

    def observe(self) -> dict[str, Array]:
        with self._lock:
            self._require_api()
            self._ensure_link()
            return read_observation(self.api, self.config, self._check, self._gripper)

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
            sent = cap_speed_norms(
                clamp_command(action, self._limits, position_m, hold_gripper=self._gripper)
            )
            c = self.config
            twist = [float(v) * c.max_linear_mm_s for v in sent.action[:3]]
            twist += [float(v) * c.max_angular_rad_s for v in sent.action[3:6]]
            self._check(self._send_twist(twist), "vc_set_cartesian_velocity")
            if not sent.refused:
                self._send_gripper(float(sent.action[GRIPPER_INDEX]))
            return sent

    def hold(self) -> None:
        with self._lock:
            if self.connected:
                self._send_twist(ZERO_TWIST)

    def emergency_stop(self) -> None:
        with self._lock:
            self.estopped = True
            if self.connected:  # on a dead link the SDK would retry set_state(4) for 3 s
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

    def controller_safety(self) -> ControllerSafety:
        """The reduced mode, fence and TCP speed cap the controller reports now."""
        with self._lock:
            self._require_api()
            self._ensure_link()
            return read_controller_safety(self.api, self._check)

    # ------------------------------------------------------------------ internals

    def _setup(self) -> None:
        api, c = self.api, self.config
        code, codes = api.get_err_warn_code()
        self._check(code, "get_err_warn_code")
        error, warn = int(codes[0]), int(codes[1])
        if error or warn:
            log.warning(
                "xArm at %s: clearing controller error %s, warning %s found at connect",
                c.ip,
                describe_code("error", error),
                describe_code("warn", warn),
            )
        api.clean_error()
        api.clean_warn()
        self._check(api.motion_enable(enable=True), "motion_enable")
        self._check(api.set_reduced_tcp_boundary(c.fence_boundary_mm), "set_reduced_tcp_boundary")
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
        """Nothing while the link is up; else reconnect (``reconnect_attempts``) and fail this call."""
        if self.connected:
            return
        if self.config.reconnect_attempts == 0:
            raise AdapterFault("the xArm connection is lost; start a new episode (reset) to reconnect")
        attempt = self._reconnect(self.config.reconnect_attempts)
        raise AdapterFault(
            f"the xArm connection was lost and reconnected on attempt {attempt}; this tick was not sent"
        )

    def _reconnect(self, attempts: int) -> int:
        """Reconnect (a fresh SDK object, configured from scratch); the attempt that worked."""
        error: AdapterFault | None = None
        for attempt in range(1, attempts + 1):
            try:
                self.connect()
            except AdapterFault as exc:
                error = exc
                if attempt < attempts:
                    time.sleep(self.config.reconnect_delay_s)
                continue
            return attempt
        self._fault = f"the xArm connection is lost and {attempts} reconnect attempt(s) failed: {error}"
        raise AdapterFault(self._fault)

    def _drop_api(self, keep: Any = None) -> None:
        """Forget the SDK object: release its callbacks, disconnect it (unless it is ``keep``,
        the object a reconnect just opened: the SDK fake hands out one object per arm)."""
        api, self.api = self.api, None
        try:
            api.release_error_warn_changed_callback(self._on_error_warn)
            api.release_connect_changed_callback(self._on_connect_changed)
        finally:
            if api is not keep:
                api.disconnect()

    def _on_error_warn(self, data: dict[str, Any]) -> None:
        """The SDK's report thread: an error (or a warning) faults and holds the arm."""
        error = int(data.get("error_code", 0) or 0)
        warn = int(data.get("warn_code", 0) or 0)
        with self._lock:
            if warn:
                self.warnings.append(warn)
            if error:
                self._fault = f"xArm controller error {describe_code('error', error)}"
            elif warn and self.config.fault_on_warn:
                self._fault = f"xArm controller warning {describe_code('warn', warn)}"
            else:
                return
            if self.connected:
                self._send_twist(ZERO_TWIST)

    def _on_connect_changed(self, data: dict[str, Any]) -> None:
        if not data.get("connected", True):
            self._link_lost = True

    def _check(self, reply: Any, what: str) -> None:
        code = sdk_code(reply)
        if code == 0:
            return
        controller = self._uncleared_controller_code(code, what)
        returned = f"{what} returned code {code}"
        self._fault = f"xArm controller {controller}; {returned}" if controller else f"xArm {returned}"
        if self.connected and what != "vc_set_cartesian_velocity":
            self._send_twist(ZERO_TWIST)
        raise AdapterFault(self._fault)

    def _uncleared_controller_code(self, code: int, what: str) -> str:
        """For the SDK's codes 1 and 2 ("an uncleared controller error / warning exists"), which
        one, worded as the report thread words it (``_on_error_warn``): a call can meet the
        controller's error before that thread delivers it (an e-stop while the loop was
        sending), and "code 1" alone tells the operator nothing. "" when it cannot be read."""
        if code not in (SDK_UNCLEARED_ERROR, SDK_UNCLEARED_WARNING) or what == "get_err_warn_code":
            return ""
        try:
            reply, codes = self._require_api().get_err_warn_code()
            error, warn = int(codes[0]), int(codes[1])
        except Exception:  # a dead link or an odd reply: the bare code is still reported
            return ""
        if sdk_code(reply) not in (0, SDK_UNCLEARED_ERROR, SDK_UNCLEARED_WARNING):
            return ""
        if error:
            return f"error {describe_code('error', error)}"
        if warn:
            return f"warning {describe_code('warn', warn)}"
        return ""

    def _require_api(self) -> Any:
        if self.api is None:
            raise NotConnected("XArmAdapter: call connect() first")
        return self.api
