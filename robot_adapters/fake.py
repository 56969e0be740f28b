"""A fake robot that is a real implementation: a kinematic end effector for fast tests.

Each ``command`` is one control tick: the clamped velocity command is integrated for
``1 / control_rate_hz`` seconds (position and orientation), and the gripper fingers move
towards the commanded opening at a finite speed. The task is "reach a goal point and close
the gripper there" (two subtasks). Every request and every sent command is recorded; latency
(sleeps) and faults (``AdapterFault`` on the Nth command, or on demand) can be injected.

Observation keys mirror the MuJoCo adapter's low-dimensional ones:
``robot0_eef_pos`` (3,), ``robot0_eef_quat`` (4,) xyzw, ``robot0_gripper_qpos`` (2,),
``robot0_joint_pos`` (7,) (a fixed, deterministic linear map of the pose, not real IK) and
``object-state`` (6,) = goal position and goal minus end-effector position.
"""

from __future__ import annotations

import threading
import time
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
from robot_adapters.rotations import (
    axis_angle_to_quat,
    quat_conjugate,
    quat_multiply,
    quat_to_axis_angle,
)
from robot_adapters.safety import GRIPPER_INDEX, SafetyLimits, clamp_command

FINGER_OPEN_M = 0.04  # one finger's travel, fully open
_HOME_JOINTS = np.array([0.0, 0.2, 0.0, -2.6, 0.0, 2.9, 0.785])


@dataclass(frozen=True)
class FakeConfig:
    """Configuration of :class:`FakeAdapter` (units in the names)."""

    control_rate_hz: float = 30.0
    """Commands per second the fake robot integrates at [Hz]."""
    max_linear_m_s: float = 0.25
    """End-effector speed of a normalised 1.0 [m/s]."""
    max_angular_rad_s: float = 1.0
    """Rotation speed of a normalised 1.0 [rad/s]."""
    gripper_speed_m_s: float = 0.1  # finger speed
    home_position_m: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """End-effector start position [m]."""
    workspace_min_m: tuple[float, float, float] = (-0.3, -0.3, 0.8)
    """Lower corner of the workspace box [m]."""
    workspace_max_m: tuple[float, float, float] = (0.3, 0.3, 1.3)
    """Upper corner of the workspace box [m]."""
    max_axis: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    """Per-axis bound of a normalised command (x, y, z, roll, pitch, yaw)."""
    start_noise_m: float = 0.05  # uniform start offset per axis
    goal_tolerance_m: float = 0.02
    """Distance to the goal that counts as reached [m]."""
    command_latency_s: float = 0.0
    """Injected delay of each command [s]."""
    observe_latency_s: float = 0.0
    """Injected delay of each observation [s]."""
    fault_on_call: int | None = None  # the Nth command (1-based) raises AdapterFault
    seed: int = 0  # used for resets without a seed

    def __post_init__(self) -> None:
        for name in ("control_rate_hz", "max_linear_m_s", "max_angular_rad_s", "gripper_speed_m_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        if min(self.command_latency_s, self.observe_latency_s, self.start_noise_m) < 0:
            raise ValueError("latencies and start_noise_m must be >= 0")
        if self.goal_tolerance_m <= 0:
            raise ValueError("goal_tolerance_m must be positive")
        if self.fault_on_call is not None and self.fault_on_call < 1:
            raise ValueError("fault_on_call counts from 1")
        home = np.asarray(self.home_position_m)
        if not (np.all(home > self.workspace_min_m) and np.all(home < self.workspace_max_m)):
            raise ValueError("home_position_m must lie inside the workspace box")

    def limits(self) -> SafetyLimits:
        return SafetyLimits(
            max_axis=self.max_axis,
            workspace_min_m=self.workspace_min_m,
            workspace_max_m=self.workspace_max_m,
            step_m=self.max_linear_m_s / self.control_rate_hz,
        )


class FakeAdapter(RobotAdapter):
    """Kinematic end effector with a reach-and-grasp task. Thread-safe."""

    def __init__(self, config: FakeConfig | None = None) -> None:
        self.config = config or FakeConfig()
        self._limits = self.config.limits()
        self._lock = threading.RLock()
        self._connected = False
        self._rng = np.random.default_rng(self.config.seed)
        # A fixed (7, 6) map from pose offset to joint offsets: plausible, deterministic.
        self._joint_map = np.random.default_rng(12345).uniform(-1.0, 1.0, size=(7, 6))
        self.requested: list[Array] = []  # every raw request, in order
        self.sent: list[SentCommand] = []  # every clamped command, in order
        self.n_command_calls = 0
        self.n_observe_calls = 0
        self.n_holds = 0
        self.estopped = False
        self.fault: str | None = None
        self.seed: int | None = None
        self._reset_state(np.asarray(self.config.home_position_m, dtype=np.float64), np.zeros(3))

    # ------------------------------------------------------------------ interface

    @property
    def spec(self) -> AdapterSpec:
        return AdapterSpec(
            name="fake",
            scaling=ActionScaling(
                self.config.max_linear_m_s, self.config.max_angular_rad_s, self.config.control_rate_hz
            ),
            observation_shapes={
                "robot0_eef_pos": (3,),
                "robot0_eef_quat": (4,),
                "robot0_gripper_qpos": (2,),
                "robot0_joint_pos": (7,),
                "object-state": (6,),
            },
            joint_position_key="robot0_joint_pos",
            ee_position_key="robot0_eef_pos",
            n_subtasks=2,
        )

    def connect(self) -> None:
        with self._lock:
            self._connected = True

    def reset(self, seed: int | None = None) -> dict[str, Array]:
        with self._lock:
            self._require_connected()
            rng = np.random.default_rng(seed) if seed is not None else self._rng
            self.seed = seed
            home = np.asarray(self.config.home_position_m, dtype=np.float64)
            noise = self.config.start_noise_m
            start = home + rng.uniform(-noise, noise, size=3)
            lo = np.asarray(self.config.workspace_min_m)
            hi = np.asarray(self.config.workspace_max_m)
            margin = 0.25 * (hi - lo)
            goal = rng.uniform(lo + margin, hi - margin)
            self._reset_state(start, goal)
            self.fault = None
            self.estopped = False
            return self._observation()

    def observe(self) -> dict[str, Array]:
        if self.config.observe_latency_s > 0:
            time.sleep(self.config.observe_latency_s)
        with self._lock:
            self._require_connected()
            self.n_observe_calls += 1
            return self._observation()

    def command(self, action: Array) -> SentCommand:
        if self.config.command_latency_s > 0:
            time.sleep(self.config.command_latency_s)
        with self._lock:
            self._require_connected()
            self.n_command_calls += 1
            self.requested.append(np.array(action, dtype=np.float64, copy=True))
            if self.config.fault_on_call is not None and self.n_command_calls == self.config.fault_on_call:
                self.fault = f"injected fault on command call {self.n_command_calls}"
            if self.estopped:
                self._hold_locked()
                raise AdapterFault("emergency stop is active; reset() to continue")
            if self.fault is not None:
                self._hold_locked()
                raise AdapterFault(self.fault)
            sent = clamp_command(action, self._limits, self._pos, hold_gripper=self._gripper_cmd)
            self.sent.append(sent)
            self._integrate(sent.action)
            return sent

    def hold(self) -> None:
        with self._lock:
            self._hold_locked()

    def emergency_stop(self) -> None:
        with self._lock:
            self.estopped = True
            self._hold_locked()

    def progress(self) -> TaskProgress:
        with self._lock:
            return TaskProgress(success=self._highest >= 2, highest_subtask=self._highest)

    def close(self) -> None:
        with self._lock:
            self._connected = False

    # ------------------------------------------------------------------ fake controls

    def inject_fault(self, reason: str = "injected fault") -> None:
        """Make every following ``command`` raise ``AdapterFault`` until ``clear_fault``/``reset``."""
        with self._lock:
            self.fault = reason

    def clear_fault(self) -> None:
        with self._lock:
            self.fault = None

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def goal_position_m(self) -> Array:
        return self._goal.copy()

    @property
    def ee_position_m(self) -> Array:
        return self._pos.copy()

    def privileged_state(self) -> dict[str, Any]:
        """Simulator truth for scripted experts."""
        with self._lock:
            return {
                "ee_pos": self._pos.copy(),
                "ee_quat": self._quat.copy(),
                "goal_pos": self._goal.copy(),
                "finger_m": self._finger_m,
                "highest_subtask": self._highest,
            }

    # ------------------------------------------------------------------ internals

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnected("FakeAdapter: call connect() first")

    def _reset_state(self, start: Array, goal: Array) -> None:
        self._pos = start.astype(np.float64)
        self._quat = np.array([1.0, 0.0, 0.0, 0.0])  # xyzw: gripper pointing down
        self._start_quat = self._quat.copy()
        self._home = start.copy()
        self._goal = goal.astype(np.float64)
        self._finger_m = FINGER_OPEN_M
        self._gripper_cmd = -1.0
        self._highest = 0

    def _hold_locked(self) -> None:
        self.n_holds += 1

    def _integrate(self, action: Array) -> None:
        dt = 1.0 / self.config.control_rate_hz
        self._pos = self._pos + action[:3] * self.config.max_linear_m_s * dt
        rotvec = action[3:6] * self.config.max_angular_rad_s * dt
        self._quat = quat_multiply(axis_angle_to_quat(rotvec), self._quat)
        self._quat /= np.linalg.norm(self._quat)
        self._gripper_cmd = float(action[GRIPPER_INDEX])
        target = FINGER_OPEN_M * (1.0 - self._gripper_cmd) / 2.0
        step = self.config.gripper_speed_m_s * dt
        self._finger_m += float(np.clip(target - self._finger_m, -step, step))
        near = np.linalg.norm(self._goal - self._pos) <= self.config.goal_tolerance_m
        if near:
            self._highest = max(self._highest, 1)
            if self._finger_m < 0.25 * FINGER_OPEN_M:
                self._highest = 2

    def _observation(self) -> dict[str, Array]:
        rot_offset = quat_to_axis_angle(quat_multiply(self._quat, quat_conjugate(self._start_quat)))
        pose_offset = np.concatenate([self._pos - self._home, rot_offset])  # (6,)
        joints = _HOME_JOINTS + self._joint_map @ pose_offset
        return {
            "robot0_eef_pos": self._pos.copy(),
            "robot0_eef_quat": self._quat.copy(),
            "robot0_gripper_qpos": np.array([self._finger_m, -self._finger_m]),
            "robot0_joint_pos": joints,
            "object-state": np.concatenate([self._goal, self._goal - self._pos]),
        }
