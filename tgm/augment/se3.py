"""SE(3) augmentation applied consistently to a sample's point cloud and its action (as RVT-2).

A random yaw about the scene's vertical axis (through the centre of the scene bounds, up to +-45 deg) and a
random translation (up to 12.5% of the bounds' extent per axis) move the points, the action's position, its
orientation (the yaw is composed on the left: R' = Rz(yaw) R) and any extra mixup targets together, so the
target stays on the same physical spot of the scene. A draw that moves the target out of the bounds is
redrawn (a few tries, then the sample is returned unchanged): a target outside the views cannot be learned.
Numpy only, per sample, vectorised over the points.
"""

from __future__ import annotations

import numpy as np

from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.geometry import (
    canonical_euler,
    euler_to_quat,
    quat_to_euler,
    quat_to_matrix,
)

MAX_TRIES = 10


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _matrix_to_quat(m: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> quaternion xyzw (Shepperd's method, branch on the largest diagonal term)."""
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return (float(x), float(y), float(z), float(w))


def apply_se3(sample: dict, yaw: float, translation, bounds=SCENE_BOUNDS) -> dict:
    """The sample moved by a yaw (radians) about the bounds' vertical centre axis, then ``translation`` (m)."""
    b = np.asarray(bounds, np.float64)
    centre = np.array([(b[0] + b[3]) / 2, (b[1] + b[4]) / 2, 0.0])
    rot = _yaw_matrix(yaw)
    t = np.asarray(translation, np.float64)

    def move(p):
        p = np.asarray(p, np.float64).reshape(-1, 3)
        return ((p - centre) @ rot.T + centre + t).astype(np.float32)

    out = dict(sample)
    out["points"] = move(sample["points"])
    action = np.asarray(sample["action"], np.float32).copy()
    action[:3] = move(action[:3])[0]
    r = rot @ quat_to_matrix(euler_to_quat(action[3:6]))
    action[3:6] = canonical_euler(quat_to_euler(_matrix_to_quat(r)))
    out["action"] = action
    if sample.get("extra_targets") is not None and len(sample["extra_targets"]):
        out["extra_targets"] = move(sample["extra_targets"])
    return out


def se3_augment(sample: dict, rng: np.random.Generator, translation_frac: float = 0.125, yaw_deg: float = 45.0,
                bounds=SCENE_BOUNDS) -> dict:
    """A random SE(3) perturbation of the sample; the target is kept inside the bounds."""
    b = np.asarray(bounds, np.float64)
    extent = b[3:] - b[:3]
    for _ in range(MAX_TRIES):
        yaw = np.deg2rad(rng.uniform(-yaw_deg, yaw_deg))
        t = rng.uniform(-1.0, 1.0, 3) * translation_frac * extent
        out = apply_se3(sample, yaw, t, bounds)
        pos = out["action"][:3]
        if np.all(pos >= b[:3]) and np.all(pos <= b[3:]):
            return out
    return sample
