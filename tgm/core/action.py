"""The 8D keyframe action and its discrete coding (the one home of action encoding).

An action is ``[x, y, z, rx, ry, rz, gripper_open, ignore_collisions]``: a world-frame position in metres,
an orientation as extrinsic Euler angles xyz in radians (PyBullet's ``getEulerFromQuaternion`` convention),
the gripper state after the motion (1 = open) and whether the motion into the pose may ignore collisions.

Rotation is classified, as in RVT/PerAct, into ``ROTATION_BINS`` = 72 bins of 5 degrees per axis. Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tgm.core.geometry import canonical_euler, euler_to_quat, quat_to_euler, wrap_angle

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


def euler_to_bins(euler) -> np.ndarray:
    """Euler (radians, any range) -> integer bin per axis in [0, 72). Bin i covers [i*5, (i+1)*5) deg from -180."""
    e = wrap_angle(np.asarray(euler, dtype=np.float64))
    idx = np.floor((e + np.pi) / np.deg2rad(ROTATION_RESOLUTION_DEG) + 1e-9).astype(np.int64)
    return np.clip(idx, 0, ROTATION_BINS - 1)


def bins_to_euler(bins) -> np.ndarray:
    """Bin indices -> the bin-centre Euler angles in radians."""
    b = np.asarray(bins, dtype=np.float64)
    return wrap_angle(-np.pi + (b + 0.5) * np.deg2rad(ROTATION_RESOLUTION_DEG))


def symmetric_grasp_euler(euler) -> np.ndarray:
    """The same grasp with the hand turned half a turn about its own z axis (the Panda's parallel fingers look
    the same): R Rz(pi), as canonical Euler angles."""
    x, y, z, w = euler_to_quat(euler)
    return canonical_euler(quat_to_euler((y, -x, w, -z)))      # q * (0, 0, 1, 0), xyzw


def encode_rotation(euler) -> np.ndarray:
    """Orientation -> bins, after canonicalising the Euler triple (so equal orientations get equal codes)."""
    return euler_to_bins(canonical_euler(euler))


def decode_rotation(bins) -> np.ndarray:
    return bins_to_euler(bins)
