"""Depth images -> world-frame point clouds, fused across cameras and cropped to the scene bounds (numpy only).

Cameras follow the Episode contract: ``intrinsics`` [3,3] pinhole, ``extrinsic`` [4,4] camera-to-world with
OpenCV axes (x right, y down, z forward), depth metric along the optical axis. Pixel (u, v) (column, row) is
back-projected at ``(u + pixel_offset[0], v + pixel_offset[1])``, default (0, 0): the OpenCV convention, which the
recorded intrinsics follow exactly (TinyRenderer's (0, +1) pixel-centre offset is folded into their principal
point, ``tgm.sim.cameras``).
"""

from __future__ import annotations

import numpy as np

from tgm.core.bounds import SCENE_BOUNDS


def depth_to_points(depth, intrinsics, extrinsic, pixel_offset=(0.0, 0.0)) -> np.ndarray:
    """Back-project a metric depth image [H, W] into world points [H*W, 3] (float32, row-major pixel order).

    ``x_cam = (u + ou - cx) * z / fx``, ``y_cam = (v + ov - cy) * z / fy``, ``z_cam = z``; then
    ``p_world = R @ p_cam + t`` with ``[R | t]`` the camera-to-world extrinsic. Invalid depths (non-finite or
    <= 0) give non-finite points; ``fuse_cameras`` drops them.
    """
    z = np.asarray(depth, dtype=np.float32)
    if z.ndim != 2:
        raise ValueError(f"depth must be [H, W], got shape {z.shape}")
    k = np.asarray(intrinsics, dtype=np.float64)
    e = np.asarray(extrinsic, dtype=np.float64)
    h, w = z.shape
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    u = np.arange(w, dtype=np.float64) + float(pixel_offset[0])
    v = np.arange(h, dtype=np.float64) + float(pixel_offset[1])
    uu, vv = np.meshgrid(u, v)
    zz = z.astype(np.float64)
    zz = np.where(np.isfinite(zz) & (zz > 0), zz, np.nan)
    cam = np.stack([(uu - cx) * zz / fx, (vv - cy) * zz / fy, zz], axis=-1).reshape(-1, 3)
    world = cam @ e[:3, :3].T + e[:3, 3]
    return world.astype(np.float32)


def crop_mask(xyz: np.ndarray, bounds=SCENE_BOUNDS) -> np.ndarray:
    b = np.asarray(bounds, dtype=np.float32)
    # per-column comparisons (NaN and +-inf fail them, so no separate finiteness test): 4x fewer passes
    m = (xyz[:, 0] >= b[0]) & (xyz[:, 0] <= b[3])
    m &= (xyz[:, 1] >= b[1]) & (xyz[:, 1] <= b[4])
    m &= (xyz[:, 2] >= b[2]) & (xyz[:, 2] <= b[5])
    return m


def fuse_cameras(rgb, depth, intrinsics, extrinsics, bounds=SCENE_BOUNDS, pixel_offset=(0.0, 0.0)
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Fuse the cameras of one frame: rgb [C,H,W,3], depth [C,H,W], intrinsics [C,3,3], extrinsics [C,4,4].

    Returns ``(xyz float32 [N,3], rgb uint8 [N,3])`` of the valid points inside ``bounds`` (camera order, then
    row-major pixel order); extra uint8 channels after the colour (rgb [C,H,W,3 + k]) travel with each point.
    """
    rgb = np.asarray(rgb)
    depth = np.asarray(depth)
    if rgb.ndim != 4 or depth.ndim != 3 or rgb.shape[:3] != depth.shape:
        raise ValueError(f"rgb [C,H,W,3] and depth [C,H,W] must agree, got {rgb.shape} and {depth.shape}")
    pts, cols = [], []
    for c in range(depth.shape[0]):
        p = depth_to_points(depth[c], intrinsics[c], extrinsics[c], pixel_offset)
        m = crop_mask(p, bounds)
        pts.append(p[m])
        cols.append(rgb[c].reshape(-1, rgb.shape[-1])[m])
    if not pts:
        return np.zeros((0, 3), np.float32), np.zeros((0, rgb.shape[-1]), np.uint8)
    return np.concatenate(pts).astype(np.float32), np.concatenate(cols).astype(np.uint8)


def subsample(xyz: np.ndarray, rgb: np.ndarray, max_points: int, rng: np.random.Generator
              ) -> tuple[np.ndarray, np.ndarray]:
    """A seeded random subset of at most ``max_points`` points (order of the kept points preserved)."""
    n = xyz.shape[0]
    if max_points <= 0 or n <= max_points:
        return xyz, rgb
    keep = np.sort(rng.choice(n, size=max_points, replace=False))
    return xyz[keep], rgb[keep]


def labelled_cloud(rgb, depth, intrinsics, extrinsics, labels, max_points: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``fuse_cameras`` then ``subsample`` with per-pixel uint8 ``labels`` [C,H,W] (or None) travelling with each
    point: ``(xyz [N,3], rgb uint8 [N,3], labels uint8 [N] or None)``."""
    rgb = np.asarray(rgb)
    if labels is not None:
        rgb = np.concatenate([rgb, np.asarray(labels, np.uint8)[..., None]], axis=-1)
    xyz, col = fuse_cameras(rgb, depth, intrinsics, extrinsics)
    xyz, col = subsample(xyz, col, max_points, rng)
    return xyz, np.ascontiguousarray(col[:, :3]), None if labels is None else np.ascontiguousarray(col[:, 3])


def stacked_cloud(obs: dict, max_points: int, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A stacked observation (``tgm.sim.env.stack_observation``) -> its ``labelled_cloud``, the subset drawn as
    the replay draws it, labelled ``MASK_ROBOT`` on the robot's points where it has the ``robot`` mask, or with
    the full label bits where it has the ``semantic`` mask (World.observe's, a privileged diagnostic)."""
    from tgm.core.types import MASK_ROBOT

    robot, semantic = obs.get("robot"), obs.get("semantic")
    labels = np.asarray(semantic, np.uint8) if semantic is not None else \
        None if robot is None else np.asarray(robot, np.uint8) * MASK_ROBOT
    return labelled_cloud(obs["rgb"], obs["depth"], obs["intrinsics"], obs["extrinsics"], labels, max_points, rng)


__all__ = ["depth_to_points", "fuse_cameras", "crop_mask", "subsample", "labelled_cloud", "stacked_cloud"]
