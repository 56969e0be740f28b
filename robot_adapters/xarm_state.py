"""Reading an xArm's state through ``xarm-python-sdk``: observations, the controller's safety
settings, controller codes in words, and a read-only probe of an arm.

Every SDK call here is a getter (the return convention is the SDK's: ``(code, value)``, code 0
on success, -1 when the link is down). :func:`probe_arm` connects, reads one observation, the
arm's own description and the fence currently set on the controller, computes the fence the
adapter *would* set, and disconnects: it calls only :data:`READ_ONLY_CALLS`, so it moves
nothing, enables nothing and clears nothing (``blendagger stations check``). One caveat: with a
gripper, the SDK's ``get_gripper_position`` first checks (and if needed sets) the tool port's
Modbus baud rate; a communication setting, never motion.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from robot_adapters.base import AdapterFault, Array
from robot_adapters.xarm_config import XArmConfig

FINGER_OPEN_M: Final = 0.0425  # xArm Gripper: 85 mm stroke, two fingers
STATE_NAMES: Final = {1: "in motion", 2: "ready", 3: "paused", 4: "stopped", 5: "stopped", 6: "decelerating"}
READ_ONLY_CALLS: Final = frozenset(
    {
        "connect",
        "disconnect",
        "get_version",
        "get_state",
        "get_err_warn_code",
        "get_position",
        "get_servo_angle",
        "get_gripper_position",
        "get_reduced_states",
    }
)
Check = Callable[[Any, str], None]


def _import_sdk(module: str) -> Any:
    """Import a module of the optional ``xarm`` extra without the line it prints on stdout."""
    if module in sys.modules:  # no redirect (process-wide) once imported: the report thread calls here
        return sys.modules[module]
    with contextlib.redirect_stdout(io.StringIO()):  # "SDK_VERSION: ..." at first import
        return importlib.import_module(module)


def _sdk_factory(ip: str) -> Any:
    return _import_sdk("xarm.wrapper").XArmAPI(ip, is_radian=True, do_not_open=True)


def open_api(config: XArmConfig) -> Any:
    """The SDK object for ``config`` (not connected): the injected factory's, or ``XArmAPI``'s."""
    return (config.api_factory or _sdk_factory)(config.ip)


def describe_code(kind: str, code: int) -> str:
    """``"22 (Self-Collision Error)"`` for controller ``kind`` "error" or "warn" code ``code``."""
    try:
        codes = _import_sdk("xarm.core.config.x_code")
    except ImportError:  # the SDK is optional (the fake needs none): the bare number
        return str(code)
    title = (codes.ControllerError if kind == "error" else codes.ControllerWarn)(code).title["en"]
    return f"{code} ({title})"


# xArm-Python-SDK return codes (its API code table): an uncleared controller error / warning.
SDK_UNCLEARED_ERROR: Final = 1
SDK_UNCLEARED_WARNING: Final = 2


def sdk_code(value: Any) -> int:
    """The SDK's status code from a reply (a bare code, or a list whose first entry is one)."""
    code = value[0] if isinstance(value, list | tuple) and value else value
    return 0 if code is None else int(code)


def raising_check(ip: str) -> Check:
    """A ``check(reply, what)`` that raises :class:`AdapterFault` on a non-zero code."""

    def check(reply: Any, what: str) -> None:
        code = sdk_code(reply)
        if code != 0:
            raise AdapterFault(f"the xArm at {ip}: {what} returned code {code}")

    return check


def read_observation(api: Any, config: XArmConfig, check: Check, gripper_command: float) -> dict[str, Array]:
    """One observation in the project's keys and units (m, xyzw quaternion, rad).

    Without a gripper (or when it does not answer) the finger opening follows the last
    ``gripper_command`` (-1 open .. +1 closed).
    """
    code, pose = api.get_position(is_radian=True)
    check(code, "get_position")
    code, joints = api.get_servo_angle(is_radian=True)
    check(code, "get_servo_angle")
    finger = FINGER_OPEN_M * (1.0 - gripper_command) / 2.0
    if config.has_gripper:
        code, position = api.get_gripper_position()
        if code == 0 and position is not None:
            span = config.gripper_open_pos - config.gripper_closed_pos
            finger = FINGER_OPEN_M * (float(position) - config.gripper_closed_pos) / span
    return {
        "robot0_eef_pos": np.asarray(pose[:3], dtype=np.float64) / 1000.0,
        "robot0_eef_quat": rpy_to_quat(*pose[3:6]),
        "robot0_gripper_qpos": np.array([finger, -finger]),
        "robot0_joint_pos": np.asarray(joints[: config.dof], dtype=np.float64),
    }


@dataclass(frozen=True)
class ControllerSafety:
    """The reduced-mode settings the controller reports (``get_reduced_states``)."""

    reduced_mode_on: bool
    boundary_mm: tuple[int, ...]  # (x_max, x_min, y_max, y_min, z_max, z_min)
    max_tcp_speed_mm_s: float
    fence_on: bool | None  # None: firmware older than 1.2.11 does not report it


def read_controller_safety(api: Any, check: Check) -> ControllerSafety:
    code, states = api.get_reduced_states(is_radian=True)
    check(code, "get_reduced_states")
    fence_on = bool(states[5]) if len(states) > 5 else None
    return ControllerSafety(bool(states[0]), tuple(int(v) for v in states[1]), float(states[2]), fence_on)


def inside(position_m: Array, lo: Array | tuple[float, ...], hi: Array | tuple[float, ...]) -> bool:
    p = np.asarray(position_m, dtype=np.float64)
    return bool(np.all(p >= np.asarray(lo)) and np.all(p <= np.asarray(hi)))


@dataclass(frozen=True)
class XArmProbe:
    """What :func:`probe_arm` read, and what the adapter would set."""

    ip: str
    axis: int  # joints the controller reports
    version: str
    state: int
    mode: int
    error_code: int
    warn_code: int
    observation: dict[str, Array]
    safety_now: ControllerSafety
    fence_to_set_mm: tuple[int, ...]  # (x_max, x_min, y_max, y_min, z_max, z_min)
    problems: tuple[str, ...] = field(default=())  # what stops a station from starting
    notes: tuple[str, ...] = field(default=())  # worth knowing, not in the way

    def fence_box_m(self) -> tuple[Array, Array]:
        """The fence to set as (lower, upper) corners [m]."""
        b = np.asarray(self.fence_to_set_mm, dtype=np.float64) / 1000.0
        return b[[1, 3, 5]], b[[0, 2, 4]]


def probe_arm(config: XArmConfig) -> XArmProbe:
    """Connect, read, disconnect; moves nothing. :class:`AdapterFault` when unreachable."""
    api = open_api(config)
    try:
        api.connect()
    except Exception as exc:  # the SDK raises a bare Exception when the socket fails
        raise AdapterFault(f"cannot connect to the xArm at {config.ip}: {exc}") from exc
    check = raising_check(config.ip)
    try:
        if not api.connected:
            raise AdapterFault(f"cannot connect to the xArm at {config.ip}: no link after connect()")
        code, version = api.get_version()
        check(code, "get_version")
        code, state = api.get_state()
        check(code, "get_state")
        code, codes = api.get_err_warn_code()
        check(code, "get_err_warn_code")
        error, warn = int(codes[0]), int(codes[1])
        observation = read_observation(api, config, check, gripper_command=-1.0)
        safety = read_controller_safety(api, check)
        axis = int(api.axis)
        mode = int(api.mode)
    finally:
        api.disconnect()
    problems: list[str] = []
    notes: list[str] = []
    if axis != config.dof:
        problems.append(f"the arm has {axis} joints but xarm.dof is {config.dof}; set xarm.dof = {axis}")
    probe = XArmProbe(
        config.ip,
        axis,
        str(version),
        int(state),
        mode,
        int(error),
        int(warn),
        observation,
        safety,
        tuple(config.fence_boundary_mm),
    )
    tcp = observation["robot0_eef_pos"]
    if not inside(tcp, *probe.fence_box_m()):
        problems.append(
            "the TCP is outside the fence the adapter would set: the controller would stop the arm "
            "with error 35 at once; move it inside the box by hand (or from the pendant) first"
        )
    elif not inside(tcp, config.workspace_min_m, config.workspace_max_m):
        notes.append(
            "the TCP is outside the workspace box (inside the fence): commands can only move it back in"
        )
    if error:
        notes.append(
            f"controller error {describe_code('error', int(error))} is set; the server's connect clears it "
            "(clean_error): find its cause first"
        )
    if warn:
        notes.append(f"controller warning {describe_code('warn', int(warn))} is set")
    return dataclasses.replace(probe, problems=tuple(problems), notes=tuple(notes))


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
