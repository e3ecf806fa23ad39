"""Synthetic Episodes (no simulator): tiny top-down RGB-D cameras over a flat table and a piecewise-linear
gripper path through given keyframe positions. For tests and for benchmarks before real demos exist."""

from __future__ import annotations

import numpy as np

from tgm.core.geometry import euler_to_quat
from tgm.core.types import Episode
from tgm.data.episodes import EpisodeStore


def top_down_camera(center_xy=(0.1, 0.0), height: float = 1.2, size: int = 8, fov_deg: float = 50.0):
    """(intrinsics [3,3], camera-to-world [4,4]) of a camera at ``height`` looking straight down (OpenCV
    axes: image x = world +x, image y (down) = world -y, optical axis = world -z), with the simulator cameras'
    principal point (``tgm.sim.cameras.intrinsics``: cy = size/2 - 1)."""
    f = size / (2 * np.tan(np.radians(fov_deg) / 2))
    k = np.array([[f, 0, size / 2], [0, f, size / 2 - 1], [0, 0, 1]], np.float32)
    e = np.eye(4, dtype=np.float32)
    e[:3, :3] = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], np.float32)
    e[:3, 3] = (center_xy[0], center_xy[1], height)
    return k, e


def make_episode(task: str = "synthetic", seed: int = 0, keyframe_positions=None, frames_per_segment=None,
                 gripper_toggles=(), ignore_collisions=None, size: int = 8, cameras: int = 2,
                 instruction: str | None = None, variation: int = 0, stop_frames: int = 0,
                 euler=(np.pi, 0.0, 0.0)) -> Episode:
    """An episode whose gripper moves linearly from a start pose through ``keyframe_positions`` [K,3].

    ``frames_per_segment[j]`` frames lead into keyframe j (so ``keyframes = cumsum``); ``gripper_toggles`` are
    keyframe indices after which the gripper state flips; joint velocities are zero at keyframes (and for
    ``stop_frames`` frames after them). Depth sees a flat table at z = 0 (plus a raised square by seed).
    """
    rng = np.random.default_rng(seed)
    if keyframe_positions is None:
        keyframe_positions = [[0.2, 0.1, 0.2], [0.2, 0.1, 0.05], [0.0, -0.1, 0.2], [0.0, -0.1, 0.06]]
    kp = np.asarray(keyframe_positions, np.float64)
    k = len(kp)
    if frames_per_segment is None:
        frames_per_segment = [12 + int(rng.integers(0, 8)) for _ in range(k)]
    fps = [int(x) for x in frames_per_segment]
    start = np.array([0.1, 0.0, 0.45])
    pos, gopen, keyframes = [start], [1.0], []
    state = 1.0
    prev = start
    for j in range(k):
        n = fps[j]
        for i in range(1, n + 1):
            pos.append(prev + (kp[j] - prev) * i / n)
            gopen.append(state)
        keyframes.append(len(pos) - 1)
        if j in gripper_toggles:
            state = 1.0 - state
            gopen[-1] = state
        for _ in range(stop_frames):
            pos.append(kp[j].copy())
            gopen.append(state)
        prev = kp[j]
    pos = np.asarray(pos)
    t = len(pos)
    vel = np.zeros((t, 7), np.float32)
    d = np.zeros(t)
    d[1:] = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    vel[:, :] = (d * 10.0)[:, None]
    for kf in keyframes:
        vel[kf] = 0.0
    q = np.asarray(euler_to_quat(euler), np.float32)
    gripper_pose = np.concatenate([pos, np.tile(q, (t, 1))], axis=1).astype(np.float32)
    ign = np.zeros(k, np.float32) if ignore_collisions is None else np.asarray(ignore_collisions, np.float32)
    actions = np.zeros((k, 8), np.float32)
    for j in range(k):
        actions[j, :3] = kp[j]
        actions[j, 3:6] = euler
        actions[j, 6] = gopen[keyframes[j]]
        actions[j, 7] = ign[j]
    ign_frames = np.zeros(t, np.uint8)
    lo = 0
    for j, kf in enumerate(keyframes):
        ign_frames[lo:kf] = int(ign[j])
        lo = kf
    intr, extr = [], []
    for c in range(cameras):
        kk, ee = top_down_camera(center_xy=(0.1 + 0.05 * c, 0.0), size=size)
        intr.append(kk)
        extr.append(ee)
    intr = np.asarray(intr)
    extr = np.tile(np.asarray(extr)[None], (t, 1, 1, 1))
    depth = np.full((t, cameras, size, size), 1.19, np.float32)   # table surface at z ~ 0.01
    bx, by = int(rng.integers(0, size - 2)), int(rng.integers(0, size - 2))
    depth[:, :, by:by + 2, bx:bx + 2] = 1.1
    rgb = rng.integers(0, 256, size=(t, cameras, size, size, 3), dtype=np.uint8)
    return Episode(
        task=task, variation=variation, instruction=instruction or f"do the {task} thing", seed=seed, success=True,
        camera_names=[f"cam{c}" for c in range(cameras)], rgb=rgb, depth=depth.astype(np.float16),
        intrinsics=intr.astype(np.float32), extrinsics=extr.astype(np.float32), gripper_pose=gripper_pose,
        gripper_open=np.asarray(gopen, np.float32), joint_positions=np.zeros((t, 7), np.float32),
        joint_velocities=vel, ignore_collisions=ign_frames, keyframes=np.asarray(keyframes, np.int32),
        keyframe_actions=actions, control_hz=10.0)


def write_store(root, episodes) -> EpisodeStore:
    """Save episodes into a store folder and write its index."""
    store = EpisodeStore(root)
    index = {"episodes": {}}
    for ep in episodes:
        entry = store.add(ep)
        index["episodes"][entry["file"]] = entry
    store.write_index(index)
    return store


__all__ = ["make_episode", "write_store", "top_down_camera"]
