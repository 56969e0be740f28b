"""The simulated arm behind :class:`~robot_adapters.xarm_sdk_fake.FakeXArmAPI`: a kinematic TCP
that integrates the controller's Cartesian velocity on a clock, with the controller's reduced
mode (TCP speed cap) and fence (safety boundary) applied as the xArm applies them.

No SDK semantics here (codes, states, callbacks live in the fake SDK); units are the SDK's:
mm, mm/s, rad, rad/s, base frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from robot_adapters.rotations import axis_angle_to_quat, quat_multiply, quat_to_matrix
from robot_adapters.xarm_state import rpy_to_quat

FloatArray = npt.NDArray[np.float64]
NO_FENCE_MM = (9999, -9999, 9999, -9999, 9999, -9999)


class ManualClock:
    """A clock the test advances by hand (seconds)."""

    def __init__(self, start_s: float = 0.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, dt_s: float) -> None:
        self.now_s += dt_s


class SimulatedArm:
    """TCP pose, the commanded velocity and its expiry, reduced mode and fence."""

    def __init__(self, pose_mm_rad: tuple[float, ...], clock: Callable[[], float]) -> None:
        self.clock = clock
        self.pos_mm: FloatArray = np.asarray(pose_mm_rad[:3], dtype=np.float64)  # (3,)
        self.quat: FloatArray = rpy_to_quat(*pose_mm_rad[3:6])  # (4,) xyzw
        self.velocity: FloatArray = np.zeros(6)  # [mm/s x3, rad/s x3], base frame
        self.velocity_until_s = 0.0
        self.last_s = clock()
        self.boundary_mm: list[int] = list(NO_FENCE_MM)  # [x_max, x_min, y_max, y_min, z_max, z_min]
        self.fence_on = False
        self.reduced_on = False
        self.reduced_max_tcp_speed_mm_s = 250.0

    def set_velocity(self, velocity: FloatArray, duration_s: float) -> None:
        """Hold ``velocity`` (6,) for ``duration_s`` (<= 0: until replaced), from now."""
        self.velocity = np.asarray(velocity, dtype=np.float64)
        self.velocity_until_s = self.clock() + duration_s if duration_s > 0 else math.inf

    def stop(self) -> None:
        self.velocity = np.zeros(6)

    @property
    def moving(self) -> bool:
        return bool(np.any(self.velocity))

    def advance(self) -> bool:
        """Integrate up to now; True when the TCP hit the fence (it stops there)."""
        now = self.clock()
        end = min(now, self.velocity_until_s)
        dt = max(0.0, end - self.last_s)
        self.last_s = now
        if dt > 0 and self.moving:
            linear = self.velocity[:3].copy()
            speed = float(np.linalg.norm(linear))
            if self.reduced_on and speed > self.reduced_max_tcp_speed_mm_s:
                linear *= self.reduced_max_tcp_speed_mm_s / speed
            target = self.pos_mm + linear * dt
            self.quat = quat_multiply(axis_angle_to_quat(self.velocity[3:] * dt), self.quat)
            self.quat /= np.linalg.norm(self.quat)
            if self.fence_on and self.reduced_on:
                b = self.boundary_mm
                clipped = np.clip(target, [b[1], b[3], b[5]], [b[0], b[2], b[4]])
                if not np.array_equal(clipped, target):
                    self.pos_mm = clipped
                    self.stop()
                    return True
            self.pos_mm = target
        if now >= self.velocity_until_s:
            self.stop()
        return False

    def set_pose(self, pos_mm: list[float], rpy_rad: list[float]) -> None:
        self.pos_mm = np.asarray(pos_mm, dtype=np.float64)
        self.quat = rpy_to_quat(*rpy_rad)

    @property
    def rotation(self) -> FloatArray:
        return quat_to_matrix(self.quat)  # (3, 3)

    @property
    def rpy_rad(self) -> list[float]:
        m = self.rotation  # Rz(yaw) Ry(pitch) Rx(roll)
        return [
            math.atan2(m[2, 1], m[2, 2]),
            math.atan2(-m[2, 0], math.hypot(m[2, 1], m[2, 2])),
            math.atan2(m[1, 0], m[0, 0]),
        ]

    def joints_rad(self, dof: int) -> FloatArray:
        """(7,) joint angles as the SDK reports them (zeros past ``dof``): a fixed function of the
        pose, not inverse kinematics."""
        joints = np.linspace(0.1, 0.7, 7)
        joints[:dof] += 1e-3 * np.resize(np.concatenate([self.pos_mm, self.rpy_rad]), dof)
        joints[dof:] = 0.0
        return joints
