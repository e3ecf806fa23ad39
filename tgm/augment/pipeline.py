"""The per-sample augmentation a training step applies: task-guided mixup, then one SE(3) draw for the whole
mixed scene (mixing first keeps the concatenated clouds on one table; moving the mixed cloud moves every target,
including intra-task extras, with it)."""

from __future__ import annotations

import numpy as np

from tgm.augment.mixup import MixupPool
from tgm.augment.se3 import se3_augment
from tgm.core.bounds import SCENE_BOUNDS


def augment_for_training(pool: MixupPool, index: int, cfg, rng: np.random.Generator, bounds=SCENE_BOUNDS) -> dict:
    """``cfg`` is an ``AugmentConfig``: mixup as ``cfg.mixup`` says, then SE(3) if ``cfg.se3``."""
    sample = pool.mix(index, cfg.mixup)
    if cfg.se3:
        sample = se3_augment(sample, rng, cfg.translation_frac, cfg.yaw_deg, bounds)
    return sample
