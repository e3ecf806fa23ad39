"""The 8D keyframe action and its discrete coding (the one home of action encoding).

An action is ``[x, y, z, rx, ry, rz, gripper_open, ignore_collisions]``: a world-frame position in metres,
an orientation as extrinsic Euler angles xyz in radians (PyBullet's ``getEulerFromQuaternion`` convention),
the gripper state after the motion (1 = open) and whether the motion into the pose may ignore collisions.

Rotation is classified, as in RVT/PerAct, into ``ROTATION_BINS`` = 72 bins of 5 degrees per axis. Numpy only:
the simulator and the data pipeline import this module without importing torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROTATION_RESOLUTION_DEG = 5.0
ROTATION_BINS = int(round(360.0 / ROTATION_RESOLUTION_DEG))  # 72
ACTION_DIM = 8


@dataclass(frozen=True)
class Action:
    position: tuple[float, float, float]
    euler: tuple[float, float, float]
    gripper_open: bool
    ignore_collisions: bool

    def to_array(self) -> np.ndarray:
        return np.array([*self.position, *self.euler, float(self.gripper_open), float(self.ignore_collisions)],
                        dtype=np.float32)

    @classmethod
    def from_array(cls, a) -> "Action":
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        if a.shape[0] != ACTION_DIM:
            raise ValueError(f"an action has {ACTION_DIM} numbers, got {a.shape[0]}")
        return cls(tuple(float(v) for v in a[:3]), tuple(float(v) for v in a[3:6]),
                   bool(a[6] > 0.5), bool(a[7] > 0.5))

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        return euler_to_quat(self.euler)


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


def euler_to_bins(euler) -> np.ndarray:
    """Euler (radians, any range) -> integer bin per axis in [0, 72). Bin i covers [i*5, (i+1)*5) deg from -180."""
    e = wrap_angle(np.asarray(euler, dtype=np.float64))
    idx = np.floor((e + np.pi) / np.deg2rad(ROTATION_RESOLUTION_DEG) + 1e-9).astype(np.int64)
    return np.clip(idx, 0, ROTATION_BINS - 1)


def bins_to_euler(bins) -> np.ndarray:
    """Bin indices -> the bin-centre Euler angles in radians."""
    b = np.asarray(bins, dtype=np.float64)
    return wrap_angle(-np.pi + (b + 0.5) * np.deg2rad(ROTATION_RESOLUTION_DEG))


def encode_rotation(euler) -> np.ndarray:
    """Orientation -> bins, after canonicalising the Euler triple (so equal orientations get equal codes)."""
    return euler_to_bins(canonical_euler(euler))


def decode_rotation(bins) -> np.ndarray:
    return bins_to_euler(bins)
