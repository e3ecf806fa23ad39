"""Rotations and angles (numpy only): quaternions are xyzw, Euler angles extrinsic xyz as in PyBullet."""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def euler_to_quat(euler) -> tuple[float, float, float, float]:
    """Extrinsic xyz Euler (radians) to quaternion xyzw; identical to ``pybullet.getQuaternionFromEuler``."""
    r, p, y = (float(v) for v in euler)
    cr, sr = np.cos(r / 2), np.sin(r / 2)
    cp, sp = np.cos(p / 2), np.sin(p / 2)
    cy, sy = np.cos(y / 2), np.sin(y / 2)
    x = sr * cp * cy - cr * sp * sy
    yq = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    w = cr * cp * cy + sr * sp * sy
    return (float(x), float(yq), float(z), float(w))


def quat_to_euler(q) -> tuple[float, float, float]:
    """Quaternion xyzw to extrinsic xyz Euler in radians; identical to ``pybullet.getEulerFromQuaternion``."""
    x, y, z, w = (float(v) for v in q)
    sinr = 2 * (w * x + y * z)
    cosr = 1 - 2 * (x * x + y * y)
    roll = np.arctan2(sinr, cosr)
    sinp = np.clip(2 * (w * y - z * x), -1.0, 1.0)
    pitch = np.arcsin(sinp)
    siny = 2 * (w * z + x * y)
    cosy = 1 - 2 * (y * y + z * z)
    yaw = np.arctan2(siny, cosy)
    return (float(roll), float(pitch), float(yaw))


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_angle(q1, q2) -> float:
    """Geodesic angle in radians between two orientations."""
    d = abs(float(np.dot(np.asarray(q1, float), np.asarray(q2, float))))
    return float(2 * np.arccos(min(1.0, d)))


GIMBAL_EPS = 1e-6


def canonical_euler(euler) -> np.ndarray:
    """A unique Euler triple for the orientation (via the quaternion), handling the gimbal case.

    At pitch = +-90 deg only roll - yaw (pitch +90) or roll + yaw (pitch -90) is defined, and the arctan2 in
    :func:`quat_to_euler` returns whatever rounding noise makes of it; so there the yaw is set to 0 and the whole
    in-plane angle is read from the rotation matrix into roll. Equal orientations then get equal codes.
    """
    q = euler_to_quat(euler)
    roll, pitch, yaw = quat_to_euler(q)
    if abs(np.cos(pitch)) > GIMBAL_EPS:
        return np.array([roll, pitch, yaw])
    m = quat_to_matrix(q)
    # R = Ry(+-90) Rx(roll): column 1 is (+-sin roll, cos roll, 0)
    sign = 1.0 if pitch > 0 else -1.0
    return np.array([np.arctan2(sign * m[0, 1], m[1, 1]), sign * np.pi / 2, 0.0])


def down_quat(yaw: float = 0.0) -> tuple:
    """Grasp orientation pointing down with the fingers' closing axis rotated by yaw about world z."""
    return euler_to_quat((np.pi, 0.0, yaw))
