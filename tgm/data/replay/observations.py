"""The observation a replay sample carries: the cameras fused, cropped to the scene bounds and a seeded subset.

The subset is seeded by (replay seed, episode file, frame), so every copy of an observation is the same cloud and
the per-camera layout, which crops and subsamples at read time, gives the same cloud as the compact one.
"""

from __future__ import annotations

import zlib

import numpy as np

from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.pointcloud import crop_mask, depth_to_points, labelled_cloud, subsample


def _episode_seed(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _with_semantic(rgb: np.ndarray, semantic) -> np.ndarray:
    """rgb [..., 3] with the label bits (zeros where none was recorded) as a fourth channel."""
    sem = np.zeros(rgb.shape[:-1], np.uint8) if semantic is None else np.asarray(semantic, np.uint8)
    return np.concatenate([rgb, sem[..., None]], axis=-1)


def observation_cloud(ep, frame: int, max_points: int, seed: int, episode_name: str
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fused, cropped, subsampled point cloud of one frame (deterministic in (seed, episode, frame)): xyz, rgb
    and the label bits per point (``Episode.semantic``; uint8 [N], zeros where the episode has none)."""
    semantic = np.zeros(np.shape(ep.depth[frame]), np.uint8) if ep.semantic is None else ep.semantic[frame]
    rng = np.random.default_rng([int(seed), _episode_seed(episode_name), int(frame)])
    return labelled_cloud(ep.rgb[frame], ep.depth[frame], ep.intrinsics, ep.extrinsics[frame], semantic, max_points,
                          rng)


def camera_images(ep, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-camera observation of one frame as YARR stores it: rgb uint8 [C,3,H,W], point-cloud image
    float32 [C,3,H,W] (world xyz per pixel, uncropped; NaN where the depth is invalid) and the low-dim state
    float32 [1 + 7 + J] (gripper open, gripper pose, joint positions)."""
    rgb = np.asarray(ep.rgb[frame])                       # [C, H, W, 3]
    depth = np.asarray(ep.depth[frame])                   # [C, H, W]
    c, h, w = depth.shape
    pcd = np.stack([depth_to_points(depth[i], ep.intrinsics[i], ep.extrinsics[frame][i]).reshape(h, w, 3)
                    for i in range(c)])                   # [C, H, W, 3]
    low = np.concatenate([[ep.gripper_open[frame]], ep.gripper_pose[frame],
                          np.asarray(ep.joint_positions[frame]).reshape(-1)]).astype(np.float32)
    return (np.ascontiguousarray(rgb.transpose(0, 3, 1, 2)), np.ascontiguousarray(pcd.transpose(0, 3, 1, 2)),
            low)


def cloud_from_images(rgb_chw: np.ndarray, pcd_chw: np.ndarray, max_points: int, seed: int, episode_name: str,
                      frame: int, bounds=SCENE_BOUNDS, semantic: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fuse per-camera images into the sample's cloud exactly as ``observation_cloud`` does from the depth:
    camera order then row-major pixels, cropped to ``bounds``, the same seeded subset; ``semantic`` [C,H,W]."""
    xyz = np.asarray(pcd_chw, np.float32).transpose(0, 2, 3, 1).reshape(-1, 3)
    col = _with_semantic(np.asarray(rgb_chw, np.uint8).transpose(0, 2, 3, 1), semantic).reshape(-1, 4)
    m = crop_mask(xyz, bounds)
    rng = np.random.default_rng([int(seed), _episode_seed(episode_name), int(frame)])
    xyz, col = subsample(xyz[m], col[m], max_points, rng)
    return xyz, np.ascontiguousarray(col[:, :3]), np.ascontiguousarray(col[:, 3])
