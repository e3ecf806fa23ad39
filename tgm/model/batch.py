"""The training sample and its collate.

A ``Sample`` is a plain dict (so replay files, mixup and augmentation stay numpy and picklable-free)::

    points       float32 [N, 3]   world-frame xyz, cropped to the scene bounds
    rgb          uint8   [N, 3]
    instruction  str
    action       float32 [8]      tgm.core.action layout: xyz, Euler xyz (rad), gripper_open, ignore_collisions
    task         str
    extra_targets float32 [K, 3]  optional: further valid target positions (intra-task mixup, Eq. 1)
    embedding    float32 [1+T, D] optional: the instruction's features (tgm.model.text.instruction_features:
                                  pooled row, then token rows), if already computed
    gripper_open float            optional: the gripper state at the observation (1 open), proprioception
    step         int              optional: the index of the keyframe being predicted (actions taken so far)
    semantic     uint8   [N]      optional: label bits, MASK_NAMED (the object named by colour) | MASK_ROBOT

``collate`` packs a list of samples with different N into one batch: packed points with a batch index (what the
renderer takes), the text embeddings, and the targets (positions for the heatmaps, rotation bins, gripper and
collision classes).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from tgm.core.action import ACTION_DIM, encode_rotation

Sample = dict


def make_sample(points, rgb, instruction: str, action, task: str = "", **extra) -> Sample:
    s = {"points": np.asarray(points, np.float32).reshape(-1, 3), "rgb": np.asarray(rgb, np.uint8).reshape(-1, 3),
         "instruction": str(instruction), "action": np.asarray(action, np.float32).reshape(ACTION_DIM),
         "task": str(task)}
    s.update(extra)
    return s


PROPRIO_STEPS = 8                 # keyframe index one-hot, the last slot for "this many or more"
PROPRIO_DIM = 1 + PROPRIO_STEPS


def proprio_features(gripper_open, step) -> np.ndarray:
    """Low-dim state as RVT / RVT-2 feed it: gripper open (1 / 0) and the time step (here the number of keyframe
    actions taken so far, one-hot, clipped) -> float32 [PROPRIO_DIM]. Invariant under the SE(3) augmentation.
    ``None`` for either part gives zeros there (unknown)."""
    f = np.zeros(PROPRIO_DIM, np.float32)
    if gripper_open is not None:
        f[0] = 1.0 if float(gripper_open) > 0.5 else 0.0
    if step is not None:
        f[1 + min(max(int(step), 0), PROPRIO_STEPS - 1)] = 1.0
    return f


def target_positions(sample: Sample) -> np.ndarray:
    """All valid target positions of a sample [K, 3]: the action's own first, then any mixup extras."""
    first = np.asarray(sample["action"], np.float32)[None, :3]
    extra = sample.get("extra_targets")
    if extra is None or len(extra) == 0:
        return first
    return np.concatenate([first, np.asarray(extra, np.float32).reshape(-1, 3)])


def collate(samples: Sequence[Sample], text_encoder=None) -> dict:
    """List of samples -> batch dict of tensors (see module docstring)."""
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    counts = torch.tensor([len(s["points"]) for s in samples], dtype=torch.int64)
    points = torch.from_numpy(np.concatenate([np.asarray(s["points"], np.float32) for s in samples]))
    rgb = torch.from_numpy(np.concatenate([np.asarray(s["rgb"], np.uint8) for s in samples]))
    batch_index = torch.repeat_interleave(torch.arange(len(samples)), counts)
    instructions = [s["instruction"] for s in samples]
    if all("embedding" in s for s in samples):
        text = torch.from_numpy(np.stack([np.asarray(s["embedding"], np.float32) for s in samples]))
    elif text_encoder is not None:
        text = text_encoder.encode(instructions).float()
    else:
        raise ValueError("samples carry no 'embedding' and no text_encoder was given")
    actions = np.stack([np.asarray(s["action"], np.float32) for s in samples])
    targets = [target_positions(s) for s in samples]
    k = max(len(t) for t in targets)
    target_points = np.zeros((len(samples), k, 3), np.float32)
    target_mask = np.zeros((len(samples), k), bool)
    for i, t in enumerate(targets):
        target_points[i, :len(t)] = t
        target_mask[i, :len(t)] = True
    rotation_bins = np.stack([encode_rotation(a[3:6]) for a in actions])
    proprio = np.stack([proprio_features(s.get("gripper_open"), s.get("step")) for s in samples])
    semantic = {}
    if any(s.get("semantic") is not None for s in samples):     # zeros where a sample has no mask
        semantic["semantic"] = torch.from_numpy(np.concatenate([
            np.zeros(len(s["points"]), np.uint8) if s.get("semantic") is None else np.asarray(s["semantic"], np.uint8)
            for s in samples]))
    return {**semantic,
        "proprio": torch.from_numpy(proprio),
        "points": points, "rgb": rgb, "batch_index": batch_index, "batch_size": len(samples),
        "text": text, "action": torch.from_numpy(actions),
        "target_points": torch.from_numpy(target_points), "target_mask": torch.from_numpy(target_mask),
        "rotation_bins": torch.from_numpy(rotation_bins.astype(np.int64)),
        "gripper": torch.from_numpy((actions[:, 6] > 0.5).astype(np.int64)),
        "collision": torch.from_numpy((actions[:, 7] > 0.5).astype(np.int64)),
        "instructions": instructions, "tasks": [s.get("task", "") for s in samples],
    }
