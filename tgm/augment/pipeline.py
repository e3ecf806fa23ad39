"""The per-sample augmentation a training step applies: task-guided mixup, the colour swap, then one SE(3) draw
for the whole mixed scene (mixing first keeps the concatenated clouds on one table; moving the mixed cloud moves
every target, including intra-task extras, with it; the swap recolours the named object in the sample and its
intra-task partner alike)."""

from __future__ import annotations

import numpy as np

from tgm.augment.color_swap import color_distractor, color_swap
from tgm.augment.mixup import MixupPool
from tgm.augment.se3 import se3_augment
from tgm.augment.start_pose import start_pose_jitter
from tgm.core.bounds import SCENE_BOUNDS


def augment_for_training(pool: MixupPool, index: int, cfg, rng: np.random.Generator, bounds=SCENE_BOUNDS,
                         embedding: dict | None = None) -> dict:
    """``cfg`` is an ``AugmentConfig``: mixup as ``cfg.mixup`` says, the colour swap with ``cfg.color_swap_prob``
    (``embedding``: the instruction features it may switch to), the colour distractor with
    ``cfg.color_distractor_prob``, the start-pose jitter with ``cfg.start_jitter_m``, then SE(3) if ``cfg.se3``."""
    sample = pool.mix(index, cfg.mixup)
    sample = color_swap(sample, rng, cfg.color_swap_prob, embedding or {})
    sample = color_distractor(sample, rng, cfg.color_distractor_prob, pool)
    sample = start_pose_jitter(sample, rng, cfg.start_jitter_m)
    if cfg.se3:
        sample = se3_augment(sample, rng, cfg.translation_frac, cfg.yaw_deg, bounds)
    return sample
