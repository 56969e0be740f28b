"""An in-process stand-in for ``xarm.wrapper.XArmAPI``: a simulated controller, not a mock.

It implements the subset of the SDK the xArm adapter and its probe call, with the SDK's
signatures (``tests/robot_adapters/test_xarm_sdk_contract.py`` checks them against the
installed SDK) and return conventions: setters return a code, getters ``(code, value)``, -1
and ``(-1, 'xArm is not connect')`` while the link is down, motion refused with 9 unless the
arm is enabled and started, 1 while a controller error is set; ``set_fence_mode`` returns the
whole reply list once connected. States as the SDK reports them: 1 in motion, 2 ready, 4 stopped.

Motion is integrated on a clock (``time.monotonic`` or a :class:`ManualClock`): a Cartesian
velocity is held until its ``duration`` expires (then the arm stops, as firmware >= 1.8
does), reduced mode caps the linear speed, and with the fence on the TCP stops at the
boundary and the controller raises error 35. Faults are injected as they happen on a real
arm: :meth:`raise_error` / :meth:`raise_warn` (the report thread's callback fires),
:meth:`press_estop_button` (error 1, which ``clean_error`` cannot clear until
:meth:`release_estop_button`), :meth:`drop_connection` (optionally with the cable out, so
reconnects fail until :meth:`restore_connection`) and :meth:`inject_reply_code` (the next
replies of one call carry a code, e.g. 3, a reply timeout). Every call is recorded in
``calls`` with its time. Thread-safe; callbacks run after the fake's lock is released, as the
SDK's report thread runs them beside the caller's thread.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from robot_adapters.xarm_fake_arm import ManualClock, SimulatedArm

__all__ = ["FakeArmFactory", "FakeXArmAPI", "ManualClock", "SdkCall"]

NOT_CONNECTED = -1
HAS_ERROR = 1
STATE_NOT_READY = 9
ESTOP_BUTTON_ERROR = 1  # "The Emergency Stop Button on the xArm Controller is pushed in"
FENCE_ERROR = 35  # "Safety Boundary Limit"
MOVING, READY, STOPPED = 1, 2, 4
NOT_CONNECTED_REPLY = "xArm is not connect"  # what the SDK's getters return beside -1
Callback = Callable[[dict[str, Any]], None]
F = TypeVar("F", bound=Callable[..., Any])


def _locked(method: F) -> F:
    """Run ``method`` under the fake's lock, then the callbacks it queued (outside the lock)."""

    @functools.wraps(method)
    def wrapper(self: FakeXArmAPI, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            result = method(self, *args, **kwargs)
        self._flush()
        return result

    return wrapper  # type: ignore[return-value]


@dataclass
class SdkCall:
    name: str
    args: tuple[Any, ...] = ()
    kwargs: dict[str, Any] = field(default_factory=dict)
    t_s: float = 0.0  # the fake's clock when the call came


class FakeXArmAPI:
    """Simulated controller behind the subset of ``XArmAPI`` the adapter and probe use."""

    def __init__(
        self,
        port: str,
        is_radian: bool = False,
        do_not_open: bool = True,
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
        self._lock = threading.RLock()
        self._pending: list[tuple[list[Callback], dict[str, Any]]] = []
        self._connected = False
        self.arm = SimulatedArm(pose_mm_rad, clock)
        self.error_code = 0
        self.warn_code = 0
        self.estop_button_pressed = False
        self.mode = 0
        self._pending_mode = 0
        self.state = STOPPED
        self.motion_enabled = False
        self.gripper_enabled = False
        self.gripper_mode: int | None = None
        self.gripper_speed: float | None = None
        self.gripper_pos = 850.0
        self._reply_codes: dict[str, list[int]] = {}
        self._error_callbacks: list[Callback] = []
        self._connect_callbacks: list[Callback] = []
        if not do_not_open:
            self.connect()

    # ------------------------------------------------------------------ connection

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def axis(self) -> int:
        return self.dof

    @property
    def version(self) -> str:
        return "v2.5.0 (SDK fake)"

    @_locked
    def connect(
        self,
        port: str | None = None,
        baudrate: Any = None,
        timeout: Any = None,
        axis: Any = None,
        **kwargs: Any,
    ) -> None:
        self._record("connect")
        if self._connected:
            return
        if not self.connect_ok:
            raise Exception("connect socket failed")  # what the SDK raises (xarm/x3/base.py)
        self._connected = True

    @_locked
    def disconnect(self) -> None:
        self._advance()
        self._record("disconnect")
        self._connected = False
        self.arm.stop()

    @_locked
    def register_error_warn_changed_callback(self, callback: Callback | None = None) -> bool:
        self._record("register_error_warn_changed_callback")
        if callback is not None and callback not in self._error_callbacks:
            self._error_callbacks.append(callback)
        return callback is not None

    @_locked
    def register_connect_changed_callback(self, callback: Callback | None = None) -> bool:
        self._record("register_connect_changed_callback")
        if callback is not None and callback not in self._connect_callbacks:
            self._connect_callbacks.append(callback)
        return callback is not None

    @_locked
    def release_error_warn_changed_callback(self, callback: Callback | None = None) -> bool:
        self._record("release_error_warn_changed_callback")
        self._error_callbacks = [c for c in self._error_callbacks if callback is not None and c != callback]
        return True

    @_locked
    def release_connect_changed_callback(self, callback: Callback | None = None) -> bool:
        self._record("release_connect_changed_callback")
        keep = [c for c in self._connect_callbacks if callback is not None and c != callback]
        self._connect_callbacks = keep
        return True

    # ------------------------------------------------------------------ controller state

    @_locked
    def get_version(self) -> tuple[int, Any]:
        return self._get("get_version", lambda: self.version)

    @_locked
    def get_state(self) -> tuple[int, Any]:
        return self._get("get_state", lambda: self.state)

    @_locked
    def get_err_warn_code(self, show: bool = False, lang: str = "en") -> tuple[int, Any]:
        return self._get("get_err_warn_code", lambda: [self.error_code, self.warn_code])

    @_locked
    def get_reduced_states(self, is_radian: bool | None = None) -> tuple[int, Any]:
        def states() -> list[Any]:
            joint_ranges = [v for _ in range(7) for v in (-2 * math.pi, 2 * math.pi)]
            speed = math.pi if (self.default_is_radian if is_radian is None else is_radian) else 180.0
            arm = self.arm
            limits = [int(arm.reduced_on), list(arm.boundary_mm), arm.reduced_max_tcp_speed_mm_s, speed]
            return [*limits, joint_ranges, int(arm.fence_on), 0]

        return self._get("get_reduced_states", states)

    @_locked
    def clean_error(self) -> int:
        if not self._step("clean_error"):
            return NOT_CONNECTED
        if self.error_code and not self.estop_button_pressed:
            self.error_code = 0
            self._notify_error_warn()
        return 0

    @_locked
    def clean_warn(self) -> int:
        if not self._step("clean_warn"):
            return NOT_CONNECTED
        if self.warn_code:
            self.warn_code = 0
            self._notify_error_warn()
        return 0

    @_locked
    def motion_enable(self, enable: bool = True, servo_id: int | None = None) -> int:
        if not self._step("motion_enable", enable, servo_id=servo_id):
            return NOT_CONNECTED
        self.motion_enabled = bool(enable) and not self.estop_button_pressed
        return 0

    @_locked
    def set_mode(self, mode: int = 0, detection_param: int = 0) -> int:
        if not self._step("set_mode", mode):
            return NOT_CONNECTED
        self._pending_mode = mode
        return 0

    @_locked
    def set_state(self, state: int = 0) -> int:
        if not self._step("set_state", state):
            return NOT_CONNECTED
        if state == 0:
            self.mode = self._pending_mode
            self.state = READY if self.motion_enabled and not self.error_code else STOPPED
        else:
            self.state = state
            self.arm.stop()
        return 0

    @_locked
    def emergency_stop(self) -> None:
        self._step("emergency_stop")
        self.state = STOPPED
        self.arm.stop()

    @_locked
    def set_reduced_tcp_boundary(self, boundary: list[int]) -> int:
        if not self._step("set_reduced_tcp_boundary", list(boundary)):
            return NOT_CONNECTED
        b = [int(v) for v in boundary]  # the SDK sorts each pair to (max, min)
        self.arm.boundary_mm = [max(b[0], b[1]), min(b[0], b[1]), max(b[2], b[3]), min(b[2], b[3])]
        self.arm.boundary_mm += [max(b[4], b[5]), min(b[4], b[5])]
        return 0

    @_locked
    def set_fence_mode(self, on: bool) -> int | list[int]:
        if not self._step("set_fence_mode", on):
            return NOT_CONNECTED  # the SDK's connection check answers a bare code
        self.arm.fence_on = bool(on)
        return [0]  # the real SDK returns the command's whole reply here

    @_locked
    def set_reduced_max_tcp_speed(self, speed: float) -> int:
        return self._set("set_reduced_max_tcp_speed", speed, "reduced_max_tcp_speed_mm_s", float, self.arm)

    @_locked
    def set_reduced_mode(self, on: bool) -> int:
        return self._set("set_reduced_mode", on, "reduced_on", bool, self.arm)

    # ------------------------------------------------------------------ gripper

    @_locked
    def set_gripper_mode(self, mode: int, **kwargs: Any) -> int:
        return self._set("set_gripper_mode", mode, "gripper_mode", int)

    @_locked
    def set_gripper_enable(self, enable: bool, **kwargs: Any) -> int:
        return self._set("set_gripper_enable", enable, "gripper_enabled", bool)

    @_locked
    def set_gripper_speed(self, speed: float, **kwargs: Any) -> int:
        return self._set("set_gripper_speed", speed, "gripper_speed", float)

    @_locked
    def set_gripper_position(
        self,
        pos: float,
        wait: bool = False,
        speed: float | None = None,
        auto_enable: bool = False,
        timeout: float | None = None,
        **kwargs: Any,
    ) -> int:
        if not self._step("set_gripper_position", pos, wait=wait, speed=speed):
            return NOT_CONNECTED
        if not self.gripper_enabled:
            return STATE_NOT_READY
        self.gripper_pos = float(pos)
        return 0

    @_locked
    def get_gripper_position(self, **kwargs: Any) -> tuple[int, Any]:
        return self._get("get_gripper_position", lambda: self.gripper_pos)

    # ------------------------------------------------------------------ motion

    @_locked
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
        injected = self._injected("vc_set_cartesian_velocity")
        if injected:
            return injected
        if self.error_code:
            return HAS_ERROR
        if self.mode != 5 or self.state not in (MOVING, READY) or not self.motion_enabled:
            return STATE_NOT_READY
        radian = self.default_is_radian if is_radian is None else is_radian
        v = np.asarray(speeds[:6], dtype=np.float64)
        if not radian:
            v[3:] = np.radians(v[3:])
        if is_tool_coord:
            rot = self.arm.rotation
            v = np.concatenate([rot @ v[:3], rot @ v[3:]])
        self.arm.set_velocity(v, duration)
        self.state = MOVING if self.arm.moving else READY
        return 0

    @_locked
    def set_position(
        self,
        x: float | None = None,
        y: float | None = None,
        z: float | None = None,
        roll: float | None = None,
        pitch: float | None = None,
        yaw: float | None = None,
        radius: float | None = None,
        speed: float | None = None,
        mvacc: float | None = None,
        mvtime: float | None = None,
        relative: bool = False,
        is_radian: bool | None = None,
        wait: bool = False,
        timeout: float | None = None,
        **kwargs: Any,
    ) -> int:
        if not self._step(
            "set_position", x, y, z, roll, pitch, yaw, speed=speed, is_radian=is_radian, wait=wait
        ):
            return NOT_CONNECTED
        if self.mode != 0 or self.state not in (MOVING, READY):
            return STATE_NOT_READY
        radian = self.default_is_radian if is_radian is None else is_radian
        rpy = self.arm.rpy_rad
        angles = [
            rpy[i] if a is None else (a if radian else math.radians(a))
            for i, a in enumerate((roll, pitch, yaw))
        ]
        self.arm.set_pose(
            [self.arm.pos_mm[i] if v is None else float(v) for i, v in enumerate((x, y, z))], angles
        )
        return 0

    @_locked
    def get_position(self, is_radian: bool | None = None) -> tuple[int, Any]:
        def pose() -> list[float]:
            radian = self.default_is_radian if is_radian is None else is_radian
            rpy = self.arm.rpy_rad
            angles = rpy if radian else [math.degrees(a) for a in rpy]
            return [*(float(v) for v in self.arm.pos_mm), *angles]

        return self._get("get_position", pose, is_radian=is_radian)

    @_locked
    def get_servo_angle(
        self, servo_id: int | None = None, is_radian: bool | None = None, is_real: bool = False
    ) -> tuple[int, Any]:
        def angles() -> Any:
            radian = self.default_is_radian if is_radian is None else is_radian
            joints = self.arm.joints_rad(self.dof)  # (7,): the SDK always reports 7
            values = [float(j if radian else math.degrees(j)) for j in joints]
            return values if servo_id is None else values[servo_id - 1]

        return self._get("get_servo_angle", angles, servo_id=servo_id, is_radian=is_radian)

    # ------------------------------------------------------------------ test controls

    @_locked
    def raise_error(self, code: int) -> float:
        """The controller reports error ``code``: it stops (state 4) and the callback fires.

        Returns the fake's clock when the error took effect: a call recorded before it may carry
        a time after a clock read taken just before this call, as the loop runs on its own thread.
        """
        self._advance()
        self._stop_with_error(code)
        return self.clock()

    @_locked
    def raise_warn(self, code: int) -> None:
        self._advance()
        self.warn_code = code
        self._notify_error_warn()

    @_locked
    def press_estop_button(self) -> None:
        """The control box's e-stop: motors off, error 1, not clearable until released."""
        self._advance()
        self.estop_button_pressed = True
        self.motion_enabled = False
        self._stop_with_error(ESTOP_BUTTON_ERROR)

    @_locked
    def release_estop_button(self) -> None:
        self.estop_button_pressed = False

    @_locked
    def drop_connection(self, cable_out: bool = False) -> None:
        """The link dies (calls return -1, the callback fires); ``cable_out``: reconnects fail too."""
        self._advance()
        self._connected = False  # the last velocity runs out its duration, then the arm stops
        if cable_out:
            self.connect_ok = False
        self._pending.append((list(self._connect_callbacks), {"connected": False, "reported": False}))

    @_locked
    def restore_connection(self) -> None:
        """The cable is back: the next ``connect()`` works."""
        self.connect_ok = True

    @_locked
    def inject_reply_code(self, name: str, code: int, times: int = 1) -> None:
        """The next ``times`` replies to SDK call ``name`` carry ``code`` (e.g. 3: reply timeout)."""
        self._reply_codes.setdefault(name, []).extend([code] * times)

    @_locked
    def advance(self, dt_s: float) -> None:
        """Let simulated time pass (needs a :class:`ManualClock`)."""
        if not isinstance(self.clock, ManualClock):
            raise TypeError("advance() needs FakeXArmAPI(clock=ManualClock())")
        self.clock.advance(dt_s)
        self._advance()

    @property
    @_locked
    def position_mm(self) -> npt.NDArray[np.float64]:
        """The TCP position now (3,) [mm]."""
        self._advance()
        return self.arm.pos_mm.copy()

    @property
    @_locked
    def rpy_rad(self) -> list[float]:
        self._advance()
        return self.arm.rpy_rad

    @_locked
    def call_names(self) -> list[str]:
        return [c.name for c in self.calls]

    @_locked
    def calls_named(self, name: str) -> list[SdkCall]:
        return [c for c in self.calls if c.name == name]

    # ------------------------------------------------------------------ internals

    def _record(self, name: str, *args: Any, **kwargs: Any) -> None:
        self.calls.append(SdkCall(name, args, kwargs, self.clock()))

    def _step(self, name: str, *args: Any, **kwargs: Any) -> bool:
        """Record the call, integrate motion up to now; False when not connected."""
        self._record(name, *args, **kwargs)
        self._advance()
        return self._connected

    def _injected(self, name: str) -> int:
        codes = self._reply_codes.get(name)
        return codes.pop(0) if codes else 0

    def _get(self, name: str, value: Callable[[], Any], **kwargs: Any) -> tuple[int, Any]:
        if not self._step(name, **kwargs):
            return NOT_CONNECTED, NOT_CONNECTED_REPLY
        return self._injected(name), value()

    def _set(
        self, name: str, value: Any, attribute: str, kind: Callable[[Any], Any], owner: Any = None
    ) -> int:
        if not self._step(name, value):
            return NOT_CONNECTED
        setattr(self if owner is None else owner, attribute, kind(value))
        return self._injected(name)

    def _stop_with_error(self, code: int) -> None:
        self.error_code = code
        self.state = STOPPED
        self.arm.stop()
        self._notify_error_warn()

    def _advance(self) -> None:
        if self.arm.advance():
            self._stop_with_error(FENCE_ERROR)
        elif self.state == MOVING and not self.arm.moving:
            self.state = READY

    def _notify_error_warn(self) -> None:
        """Queue the callbacks; :meth:`_flush` runs them once the lock is released."""
        self._pending.append(
            (list(self._error_callbacks), {"error_code": self.error_code, "warn_code": self.warn_code})
        )

    def _flush(self) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        for callbacks, data in pending:
            for callback in callbacks:
                callback(dict(data))


class FakeArmFactory:
    """An ``api_factory`` for one simulated arm: every call returns the same fake controller
    (as a fresh ``XArmAPI`` reaches the same arm), so a reconnect finds the arm where it was."""

    def __init__(self, **fake_kwargs: Any) -> None:
        self.fake_kwargs = fake_kwargs
        self._api: FakeXArmAPI | None = None
        self.n_opened = 0

    def __call__(self, ip: str) -> FakeXArmAPI:
        if self._api is None:
            self._api = FakeXArmAPI(ip, **self.fake_kwargs)
        self.n_opened += 1
        return self._api

    @property
    def api(self) -> FakeXArmAPI:
        if self._api is None:
            raise RuntimeError("no SDK object was opened yet")
        return self._api
