"""The episode and physics-check types shared by the simulator (which makes them) and the data pipeline."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


MASK_NAMED = 1      # label bits of ``Episode.semantic`` and a sample's ``semantic``: the object named by colour,
MASK_ROBOT = 2      # and the robot's own pixels / points


@dataclass
class Episode:
    task: str
    variation: int
    instruction: str
    seed: int
    success: bool
    camera_names: list[str]
    rgb: np.ndarray               # uint8   [T, C, H, W, 3]
    depth: np.ndarray             # float16 [T, C, H, W] metric depth along the optical axis
    intrinsics: np.ndarray        # float32 [C, 3, 3]
    extrinsics: np.ndarray        # float32 [T, C, 4, 4] camera-to-world (OpenCV axes: x right, y down, z fwd)
    gripper_pose: np.ndarray      # float32 [T, 7] position + quaternion xyzw of the grasp frame
    gripper_open: np.ndarray      # float32 [T] 1 = open
    joint_positions: np.ndarray   # float32 [T, J]
    joint_velocities: np.ndarray  # float32 [T, J]
    ignore_collisions: np.ndarray  # uint8 [T] flag of the motion leading to the next keyframe
    keyframes: np.ndarray         # int32 [K] frame index at which each annotated keyframe is reached
    keyframe_actions: np.ndarray  # float32 [K, 8] the expert's annotated actions (tgm.core.action)
    perturbation: str | None = None
    instructions: list[str] = field(default_factory=list)  # all paraphrases of the variation
    control_hz: float = 0.0
    meta: dict = field(default_factory=dict)
    # uint8 [T, C, H, W] label bits per pixel: MASK_NAMED = an object the instruction names by colour, MASK_ROBOT =
    # the robot (None: not recorded; demos before the robot bit carry MASK_NAMED only)
    semantic: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def num_keyframes(self) -> int:
        return int(self.keyframes.shape[0])

    def header(self) -> dict:
        return {
            "task": self.task, "variation": int(self.variation), "instruction": self.instruction,
            "seed": int(self.seed), "success": bool(self.success), "camera_names": list(self.camera_names),
            "perturbation": self.perturbation, "instructions": list(self.instructions),
            "control_hz": float(self.control_hz), "meta": self.meta,
            "num_frames": self.num_frames, "num_keyframes": self.num_keyframes,
        }


@dataclass
class Checkers:
    """Pluggable physics checks (None = the dependent remedy is skipped)."""
    ik_feasible: Callable[[np.ndarray, np.ndarray], bool] | None = None
    segment_collides: Callable[[np.ndarray, np.ndarray], bool] | None = None
