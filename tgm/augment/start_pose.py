"""Start-pose jitter: in an episode's first observation the robot stands at its rest pose, the same in every
episode, so a network can anchor a first target on the gripper's place instead of on the object (open_drawer's
bottom fin: docs/decisions.md). The jitter moves the robot's points of such a sample (those inside its rest-pose
link boxes) by a uniform random offset in x and y, the observation of a start pose drawn around the rest pose;
the targets stay, as the objects do."""

from __future__ import annotations

import numpy as np


def start_pose_jitter(sample: dict, rng: np.random.Generator, jitter_m: float, boxes: np.ndarray | None = None) -> dict:
    """``sample`` with its robot's points moved by up to ``jitter_m`` in x and y where it is an episode's first
    observation (``frame`` 0); every other sample, and ``jitter_m`` 0, unchanged (no random draw)."""
    if jitter_m <= 0 or sample.get("frame") != 0:
        return sample
    from tgm.sim.robot import rest_pose_mask

    pts = np.asarray(sample["points"])
    inside = rest_pose_mask(pts, boxes)
    shift = np.zeros(3, np.float32)
    shift[:2] = rng.uniform(-jitter_m, jitter_m, 2)
    out = dict(sample)
    out["points"] = np.where(inside[:, None], pts + shift, pts).astype(pts.dtype, copy=False)
    return out
