"""The four RLBench-style RGB-D cameras: front, left_shoulder, right_shoulder, wrist.

TinyRenderer's pixel centres are at (u + 0, v + 1) rather than (u + 0.5, v + 0.5) (docs/decisions.md,
``PIXEL_OFFSET``): the recorded intrinsics fold that offset into the principal point (cx = W/2 - 0, cy = H/2 - 1),
so they are exact in the OpenCV pinhole convention, ``x = (u - cx) z / fx`` for pixel column u (Open3D, OpenCV).
Extrinsics are camera-to-world in OpenCV axes (x right, y down, z forward); depth is metric along z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

CAMERA_NAMES = ("front", "left_shoulder", "right_shoulder", "wrist")
PIXEL_OFFSET = (0.0, 1.0)
NEAR, FAR = 0.02, 3.5
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# eye, target, up, vertical fov (deg); world frame: table top at z = 0, robot base at x = -0.45
STATIC_CAMERAS = {
    "front": ((0.9, 0.0, 0.58), (0.05, 0.0, 0.05), (0, 0, 1), 50.0),
    "left_shoulder": ((-0.25, 0.62, 0.72), (0.12, 0.02, 0.0), (0, 0, 1), 55.0),
    "right_shoulder": ((-0.25, -0.62, 0.72), (0.12, -0.02, 0.0), (0, 0, 1), 55.0),
}
WRIST_FOV = 70.0


@dataclass
class CameraPose:
    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_deg: float


def intrinsics(size: int, fov_deg: float) -> np.ndarray:
    """OpenCV pinhole intrinsics of a square render: the renderer's pixel offset is in the principal point."""
    f = size / (2.0 * np.tan(np.deg2rad(fov_deg) / 2.0))
    cx, cy = size / 2.0 - PIXEL_OFFSET[0], size / 2.0 - PIXEL_OFFSET[1]
    return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], np.float32)


def view_matrix(pose: CameraPose) -> list[float]:
    return pb.computeViewMatrix(list(map(float, pose.eye)), list(map(float, pose.target)),
                                list(map(float, pose.up)))


def cam_to_world(view: list[float]) -> np.ndarray:
    """Camera-to-world (OpenCV axes) from a column-major OpenGL view matrix."""
    v = np.asarray(view, np.float64).reshape(4, 4).T
    return (np.linalg.inv(v) @ _GL_TO_CV).astype(np.float32)


def linear_depth(buffer: np.ndarray) -> np.ndarray:
    return FAR * NEAR / (FAR - (FAR - NEAR) * buffer)


def wrist_pose(hand_pos, hand_quat) -> CameraPose:
    """Mounted on the hand, looking along the approach (z) axis of the grasp frame."""
    from tgm.core.geometry import quat_to_matrix

    r = quat_to_matrix(hand_quat)
    eye = np.asarray(hand_pos) + r @ np.array([0.05, 0.0, 0.02])
    target = eye + r @ np.array([0.0, 0.0, 0.3])
    return CameraPose(eye, target, r @ np.array([1.0, 0.0, 0.0]), WRIST_FOV)


def render(client: int, pose: CameraPose, size: int, light_color=None, light_direction=None,
           segmentation: bool = False):
    """RGB uint8 [H,W,3], metric depth float32 [H,W], intrinsics, camera-to-world extrinsic; with
    ``segmentation`` a fifth item, the body id of every pixel int32 [H,W] (-1 = background)."""
    view = view_matrix(pose)
    proj = pb.computeProjectionMatrixFOV(pose.fov_deg, 1.0, NEAR, FAR)
    kwargs = {}
    if light_color is not None:
        kwargs["lightColor"] = list(map(float, light_color))
    if light_direction is not None:
        kwargs["lightDirection"] = list(map(float, light_direction))
    flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
    _, _, rgba, depth, seg = pb.getCameraImage(size, size, view, proj, renderer=pb.ER_TINY_RENDERER,
                                               flags=flags, shadow=0, physicsClientId=client, **kwargs)
    rgb = np.asarray(rgba, np.uint8).reshape(size, size, 4)[..., :3]
    z = linear_depth(np.asarray(depth, np.float32).reshape(size, size))
    out = (rgb, z.astype(np.float32), intrinsics(size, pose.fov_deg), cam_to_world(view))
    return (*out, np.asarray(seg, np.int32).reshape(size, size)) if segmentation else out
