"""A fake of the ``xarm.wrapper.XArmAPI`` boundary that is a real implementation (no hardware).

It keeps the SDK's conventions where the adapter depends on them: return codes (0, -1 not
connected, 1 has error, 9 not ready), ``is_radian`` defaulting to the constructor's value (the
SDK's default is degrees), ``get_servo_angle`` returning 7 angles whatever the arm, the
``[x_max, x_min, ...]`` order of ``set_reduced_tcp_boundary``, ``set_fence_mode`` returning a
list, mode changes taking effect at ``set_state(0)``, and ``vc_set_cartesian_velocity``
needing mode 5 and state 0. Motion: the commanded TCP velocity is integrated on the injected
clock (position in mm, orientation as an axis-angle rate in the base frame) until ``duration``
expires; reduced mode caps the linear speed; with the fence on, the TCP stops at the boundary
and the controller raises error 35 (through the registered callback, as the report thread
would). Controller errors/warnings and disconnects are injected with :meth:`raise_error`,
:meth:`raise_warn` and :meth:`drop_connection`. Every call is recorded in ``calls``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from robot_adapters.rotations import axis_angle_to_quat, quat_multiply, quat_to_matrix
from robot_adapters.xarm import rpy_to_quat

NOT_CONNECTED = -1
HAS_ERROR = 1
STATE_NOT_READY = 9
FENCE_ERROR = 35  # "safety boundary limit"
Callback = Callable[[dict[str, Any]], None]


@dataclass
class SdkCall:
    name: str
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)


class ManualClock:
    """A clock the test advances by hand (seconds)."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        self.now_s += dt_s


class FakeXArmAPI:
    """Simulated controller behind the subset of ``XArmAPI`` that :class:`XArmAdapter` uses."""

    def __init__(
        self,
        port: str,
        is_radian: bool = False,
        dof: int = 7,
        pose_mm_rad: tuple[float, ...] = (400.0, 0.0, 250.0, math.pi, 0.0, 0.0),
        clock: Callable[[], float] = time.monotonic,
        connect_ok: bool = True,
    ) -> None:
        self.port = port
        self.default_is_radian = is_radian
        self.dof = dof
        self.clock = clock
        self.connect_ok = connect_ok
        self.calls: list[SdkCall] = []
        self._connected = False
        self._pos_mm = np.asarray(pose_mm_rad[:3], dtype=np.float64)
        self._quat = rpy_to_quat(*pose_mm_rad[3:6])
        self._home_joints = np.linspace(0.1, 0.7, 7)
        self.velocity = np.zeros(6)  # [mm/s x3, rad/s x3], base frame
        self.velocity_until_s = 0.0
        self._last_s = clock()
        self.error_code = 0
        self.warn_code = 0
        self.mode = 0
        self._pending_mode = 0
        self.state = 4
        self.motion_enabled = False
        self.boundary_mm: list[int] | None = None  # [x_max, x_min, y_max, y_min, z_max, z_min]
        self.fence_on = False
        self.reduced_on = False
        self.reduced_max_tcp_speed_mm_s: float | None = None
        self.gripper_enabled = False
        self.gripper_mode: int | None = None
        self.gripper_speed: float | None = None
        self.gripper_pos = 850.0
        self._error_callbacks: list[Callback] = []
        self._connect_callbacks: list[Callback] = []

    # ------------------------------------------------------------------ connection

    @property
    def connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        self._record("connect")
        if not self.connect_ok:
            raise Exception("connect socket failed")  # what the SDK raises (xarm/x3/base.py)
        self._connected = True
        self._last_s = self.clock()

    def disconnect(self) -> None:
        self._record("disconnect")
        self._connected = False
        self.velocity = np.zeros(6)

    def register_error_warn_changed_callback(self, callback: Callback) -> bool:
        self._record("register_error_warn_changed_callback")
        self._error_callbacks.append(callback)
        return True

    def register_connect_changed_callback(self, callback: Callback) -> bool:
        self._record("register_connect_changed_callback")
        self._connect_callbacks.append(callback)
        return True

    def release_error_warn_changed_callback(self, callback: Any = None) -> bool:
        self._record("release_error_warn_changed_callback")
        self._error_callbacks = [c for c in self._error_callbacks if callback is not None and c != callback]
        return True

    def release_connect_changed_callback(self, callback: Any = None) -> bool:
        self._record("release_connect_changed_callback")
        self._connect_callbacks = [
            c for c in self._connect_callbacks if callback is not None and c != callback
        ]
        return True

    # ------------------------------------------------------------------ controller state

    def clean_error(self) -> int:
        if not self._step("clean_error"):
            return NOT_CONNECTED
        if self.error_code:
            self.error_code = 0
            self._notify_error_warn()
        return 0

    def clean_warn(self) -> int:
        if not self._step("clean_warn"):
            return NOT_CONNECTED
        if self.warn_code:
            self.warn_code = 0
            self._notify_error_warn()
        return 0

    def motion_enable(self, enable: bool = True, servo_id: int | None = None) -> int:
        if not self._step("motion_enable", enable, servo_id=servo_id):
            return NOT_CONNECTED
        self.motion_enabled = bool(enable)
        return 0

    def set_mode(self, mode: int = 0) -> int:
        if not self._step("set_mode", mode):
            return NOT_CONNECTED
        self._pending_mode = mode
        return 0

    def set_state(self, state: int = 0) -> int:
        if not self._step("set_state", state):
            return NOT_CONNECTED
        if state == 0:
            self.mode = self._pending_mode
            self.state = 0 if self.motion_enabled and not self.error_code else 4
        else:
            self.state = state
            self.velocity = np.zeros(6)
        return 0

    def emergency_stop(self) -> None:
        self._step("emergency_stop")
        self.state = 4
        self.velocity = np.zeros(6)

    def set_reduced_tcp_boundary(self, boundary: list[int]) -> int:
        if not self._step("set_reduced_tcp_boundary", list(boundary)):
            return NOT_CONNECTED
        b = [int(v) for v in boundary]
        self.boundary_mm = [max(b[0], b[1]), min(b[0], b[1]), max(b[2], b[3]), min(b[2], b[3])]
        self.boundary_mm += [max(b[4], b[5]), min(b[4], b[5])]
        return 0

    def set_fence_mode(self, on: bool) -> list[int]:
        if not self._step("set_fence_mode", on):
            return [NOT_CONNECTED]
        self.fence_on = bool(on)
        return [0]  # the real SDK returns the command's whole reply here

    def set_reduced_max_tcp_speed(self, speed: float) -> int:
        if not self._step("set_reduced_max_tcp_speed", speed):
            return NOT_CONNECTED
        self.reduced_max_tcp_speed_mm_s = float(speed)
        return 0

    def set_reduced_mode(self, on: bool) -> int:
        if not self._step("set_reduced_mode", on):
            return NOT_CONNECTED
        self.reduced_on = bool(on)
        return 0

    # ------------------------------------------------------------------ gripper

    def set_gripper_mode(self, mode: int) -> int:
        if not self._step("set_gripper_mode", mode):
            return NOT_CONNECTED
        self.gripper_mode = mode
        return 0

    def set_gripper_enable(self, enable: bool) -> int:
        if not self._step("set_gripper_enable", enable):
            return NOT_CONNECTED
        self.gripper_enabled = bool(enable)
        return 0

    def set_gripper_speed(self, speed: float) -> int:
        if not self._step("set_gripper_speed", speed):
            return NOT_CONNECTED
        self.gripper_speed = float(speed)
        return 0

    def set_gripper_position(self, pos: float, wait: bool = False, speed: float | None = None) -> int:
        if not self._step("set_gripper_position", pos, wait=wait, speed=speed):
            return NOT_CONNECTED
        if not self.gripper_enabled:
            return STATE_NOT_READY
        self.gripper_pos = float(pos)
        return 0

    def get_gripper_position(self) -> tuple[int, Any]:
        if not self._step("get_gripper_position"):
            return NOT_CONNECTED, None
        return 0, self.gripper_pos

    # ------------------------------------------------------------------ motion

    def vc_set_cartesian_velocity(
        self,
        speeds: list[float],
        is_radian: bool | None = None,
        is_tool_coord: bool = False,
        duration: float = -1,
    ) -> int:
        recorded = {"is_radian": is_radian, "is_tool_coord": is_tool_coord, "duration": duration}
        if not self._step("vc_set_cartesian_velocity", list(speeds), **recorded):
            return NOT_CONNECTED
        if self.error_code:
            return HAS_ERROR
        if self.mode != 5 or self.state not in (0, 1) or not self.motion_enabled:
            return STATE_NOT_READY
        radian = self.default_is_radian if is_radian is None else is_radian
        v = np.asarray(speeds[:6], dtype=np.float64)
        if not radian:
            v[3:] = np.radians(v[3:])
        if is_tool_coord:
            rot = quat_to_matrix(self._quat)
            v = np.concatenate([rot @ v[:3], rot @ v[3:]])
        self.velocity = v
        self.velocity_until_s = self.clock() + duration if duration > 0 else math.inf
        self.state = 1 if np.any(v) else 0
        return 0

    def set_position(
        self,
        x: float,
        y: float,
        z: float,
        roll: float,
        pitch: float,
        yaw: float,
        speed: float | None = None,
        is_radian: bool | None = None,
        wait: bool = False,
        **kwargs: Any,
    ) -> int:
        if not self._step(
            "set_position", x, y, z, roll, pitch, yaw, speed=speed, is_radian=is_radian, wait=wait
        ):
            return NOT_CONNECTED
        if self.mode != 0 or self.state not in (0, 1):
            return STATE_NOT_READY
        radian = self.default_is_radian if is_radian is None else is_radian
        angles = [a if radian else math.radians(a) for a in (roll, pitch, yaw)]
        self._pos_mm = np.array([x, y, z], dtype=np.float64)
        self._quat = rpy_to_quat(*angles)
        return 0

    def get_position(self, is_radian: bool | None = None) -> tuple[int, list[float]]:
        if not self._step("get_position", is_radian=is_radian):
            return NOT_CONNECTED, []
        radian = self.default_is_radian if is_radian is None else is_radian
        rpy = self.rpy_rad
        angles = rpy if radian else [math.degrees(a) for a in rpy]
        return 0, [*(float(v) for v in self._pos_mm), *angles]

    def get_servo_angle(self, servo_id: int | None = None, is_radian: bool | None = None) -> tuple[int, Any]:
        if not self._step("get_servo_angle", servo_id=servo_id, is_radian=is_radian):
            return NOT_CONNECTED, []
        radian = self.default_is_radian if is_radian is None else is_radian
        joints = self._home_joints.copy()  # (7,) rad; a deterministic function of the pose
        joints[: self.dof] += 1e-3 * np.resize(np.concatenate([self._pos_mm, self.rpy_rad]), self.dof)
        joints[self.dof :] = 0.0
        values = [float(j if radian else math.degrees(j)) for j in joints]
        return 0, values if servo_id is None else values[servo_id - 1]

    # ------------------------------------------------------------------ test controls

    def raise_error(self, code: int) -> None:
        """The controller reports error ``code``: it stops (state 4) and the callback fires."""
        self._advance()
        self.error_code = code
        self.state = 4
        self.velocity = np.zeros(6)
        self._notify_error_warn()

    def raise_warn(self, code: int) -> None:
        self._advance()
        self.warn_code = code
        self._notify_error_warn()

    def drop_connection(self) -> None:
        """The link dies: calls return -1 and the connect-changed callback fires."""
        self._advance()
        self._connected = False
        for callback in list(self._connect_callbacks):
            callback({"connected": False, "reported": False})

    def advance(self, dt_s: float) -> None:
        """Let simulated time pass (needs a :class:`ManualClock`)."""
        if not isinstance(self.clock, ManualClock):
            raise TypeError("advance() needs FakeXArmAPI(clock=ManualClock())")
        self.clock.advance(dt_s)
        self._advance()

    @property
    def position_mm(self) -> npt.NDArray[np.float64]:
        self._advance()
        return self._pos_mm.copy()

    @property
    def rpy_rad(self) -> list[float]:
        m = quat_to_matrix(self._quat)  # (3, 3) = Rz(yaw) Ry(pitch) Rx(roll)
        return [
            math.atan2(m[2, 1], m[2, 2]),
            math.atan2(-m[2, 0], math.hypot(m[2, 1], m[2, 2])),
            math.atan2(m[1, 0], m[0, 0]),
        ]

    def call_names(self) -> list[str]:
        return [c.name for c in self.calls]

    def calls_named(self, name: str) -> list[SdkCall]:
        return [c for c in self.calls if c.name == name]

    # ------------------------------------------------------------------ internals

    def _record(self, name: str, *args: Any, **kwargs: Any) -> None:
        self.calls.append(SdkCall(name, args, kwargs))

    def _step(self, name: str, *args: Any, **kwargs: Any) -> bool:
        """Record the call, integrate motion up to now; False when not connected."""
        self._record(name, *args, **kwargs)
        self._advance()
        return self._connected

    def _advance(self) -> None:
        now = self.clock()
        end = min(now, self.velocity_until_s)
        dt = max(0.0, end - self._last_s)
        self._last_s = now
        if dt <= 0 or not np.any(self.velocity):
            if now >= self.velocity_until_s:
                self.velocity = np.zeros(6)
            return
        linear = self.velocity[:3].copy()
        speed = float(np.linalg.norm(linear))
        if self.reduced_on and self.reduced_max_tcp_speed_mm_s is not None and speed > 0:
            linear *= min(1.0, self.reduced_max_tcp_speed_mm_s / speed)
        target = self._pos_mm + linear * dt
        self._quat = quat_multiply(axis_angle_to_quat(self.velocity[3:] * dt), self._quat)
        self._quat /= np.linalg.norm(self._quat)
        if self.fence_on and self.reduced_on and self.boundary_mm is not None:
            b = self.boundary_mm
            lo = np.array([b[1], b[3], b[5]], dtype=np.float64)
            hi = np.array([b[0], b[2], b[4]], dtype=np.float64)
            clipped = np.clip(target, lo, hi)
            if not np.array_equal(clipped, target):
                self._pos_mm = clipped
                self.raise_error(FENCE_ERROR)
                return
        self._pos_mm = target
        if now >= self.velocity_until_s:
            self.velocity = np.zeros(6)
            self.state = 0 if self.state == 1 else self.state

    def _notify_error_warn(self) -> None:
        for callback in list(self._error_callbacks):
            callback({"error_code": self.error_code, "warn_code": self.warn_code})
