"""Quaternion helpers in robosuite's convention: ``(x, y, z, w)``, unit norm."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a * b`` of two (4,) xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conjugate(q: FloatArray) -> FloatArray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def axis_angle_to_quat(rotvec: FloatArray) -> FloatArray:
    """(3,) rotation vector (axis * angle in rad) -> (4,) xyzw quaternion."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = rotvec / angle
    return np.concatenate([axis * np.sin(angle / 2.0), [np.cos(angle / 2.0)]])


def quat_to_axis_angle(q: FloatArray) -> FloatArray:
    """(4,) xyzw quaternion -> (3,) rotation vector with angle in [0, pi]."""
    q = q / np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    sin_half = float(np.linalg.norm(q[:3]))
    if sin_half < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(sin_half, q[3])
    out: FloatArray = q[:3] / sin_half * angle
    return out


def quat_error(target: FloatArray, current: FloatArray) -> FloatArray:
    """Rotation vector (world frame) that turns ``current`` into ``target``."""
    return quat_to_axis_angle(quat_multiply(target, quat_conjugate(current)))


def quat_to_matrix(q: FloatArray) -> FloatArray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_axis_angle(m: FloatArray) -> FloatArray:
    """(3, 3) rotation matrix -> (3,) rotation vector (log map), robust near 0 and pi."""
    cos = np.clip((np.trace(m) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-9:
        return np.zeros(3)
    if angle > np.pi - 1e-6:
        # Axis from the largest diagonal entry of (m + I) / 2.
        b = (m + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(b)))
        axis = b[:, i] / np.sqrt(max(b[i, i], 1e-12))
        flipped: FloatArray = axis / np.linalg.norm(axis) * angle
        return flipped
    vec = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    out: FloatArray = vec / (2.0 * np.sin(angle)) * angle
    return out


def rot_z(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of_matrix(m: FloatArray) -> float:
    return float(np.arctan2(m[1, 0], m[0, 0]))


def nearest_yaw(target: float, current: float, period: float) -> float:
    """The yaw ``target + k * period`` closest to ``current`` (an object's equivalent grasp yaws)."""
    return float(target + period * np.round((current - target) / period))
