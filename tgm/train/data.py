"""The training data path on ``torch.utils.data``: one item per training step.

The replay sampler runs in the training process (its state is what a checkpoint saves), handing each step's
sample indices to the dataset; the dataset does the per-sample work (task-guided mixup, SE(3), collate, and the
stage-2 crop noise's uniform draws) in ``train.workers`` worker processes (0: in the training process). Every
draw of step ``s`` comes from generators seeded by (seed, s) alone, so which worker builds a step changes
nothing: the weights of a run are the same for any worker count, and a resumed run matches an uninterrupted one.
A data-parallel rank builds the whole global batch's augmentation (the draws are sequential in one generator per
step) and collates its own contiguous shard of it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

MIXUP_KEYS = ("samples", "intra_task", "cross_task", "both", "color_swap", "color_distractor")


class StepIndices(Sampler):
    """(step, sample indices) for steps ``start .. stop - 1`` from the replay sampler, which it advances. The
    loader prefetches ahead of training, so the sampler's state after each step is kept until the trainer asks
    for it (``state_after``) for that step's checkpoint."""

    def __init__(self, sampler, start: int, stop: int):
        self.sampler, self.start, self.stop = sampler, int(start), int(stop)
        self.states: dict[int, dict] = {}

    def __len__(self) -> int:
        return self.stop - self.start

    def __iter__(self):
        for step in range(self.start, self.stop):
            idx = self.sampler.next_batch()
            self.states[step] = self.sampler.state_dict()
            yield step, idx

    def state_after(self, step: int) -> dict:
        """The replay sampler's state once step ``step``'s indices were drawn; forgets the steps before it."""
        for s in [s for s in self.states if s < step]:
            del self.states[s]
        return self.states[step]


class StepBatches(Dataset):
    """``dataset[(step, indices)]`` -> that step's collated batch (this rank's shard), with ``"stage2_rand"``
    [b, 3] (the crop noise's uniform draws), ``"step"`` and ``"mixup_counts"`` (over the global batch)."""

    def __init__(self, samples: list[dict], augment_cfg, seed: int, rank: int = 0, world: int = 1,
                 embedding: dict | None = None):
        from tgm.augment.mixup import MixupPool

        self.pool = MixupPool(samples, np.random.default_rng(seed))
        self.embedding = embedding or {}
        self.augment, self.seed, self.rank, self.world = augment_cfg, int(seed), int(rank), int(world)

    def __getitem__(self, item) -> dict:
        from tgm.augment.mixup import applied_mixups
        from tgm.augment.pipeline import augment_for_training
        from tgm.model.batch import collate

        step, idx = item
        rng = np.random.default_rng([self.seed, step])
        self.pool.rng = rng
        smps = [augment_for_training(self.pool, int(i), self.augment, rng, embedding=self.embedding) for i in idx]
        counts = dict.fromkeys(MIXUP_KEYS, 0)
        for smp in smps:
            kinds = applied_mixups(smp)
            counts["samples"] += 1
            counts["intra_task"] += "intra_task" in kinds
            counts["cross_task"] += "cross_task" in kinds
            counts["both"] += len(kinds) == 2
            counts["color_swap"] += "color_swap" in smp
            counts["color_distractor"] += "color_distractor" in smp
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + step)
        rand = torch.rand(len(smps), 3, generator=gen)
        lo, hi = shard(len(smps), self.rank, self.world)
        batch = collate(smps[lo:hi])
        batch.update(stage2_rand=rand[lo:hi], step=int(step), mixup_counts=counts)
        return batch


def shard(n: int, rank: int, world: int) -> tuple[int, int]:
    """This rank's contiguous slice of a global batch of ``n`` (``n`` a multiple of ``world``)."""
    if n % world:
        raise ValueError(f"train.batch_size {n} is not a multiple of train.devices {world}")
    k = n // world
    return rank * k, (rank + 1) * k


def _keep(item):
    return item


def _worker_init(_worker_id: int) -> None:
    torch.set_num_threads(1)          # the workers augment in numpy; the training process owns the cores


def step_loader(dataset: StepBatches, indices: StepIndices, workers: int, pin_memory: bool) -> DataLoader:
    """The DataLoader over ``indices``: ``workers`` processes (0: in this process), pinned host memory for a
    CUDA device (the trainer copies with ``non_blocking``)."""
    kw = {"prefetch_factor": 2, "persistent_workers": False, "worker_init_fn": _worker_init} if workers else {}
    return DataLoader(dataset, batch_size=None, sampler=indices, num_workers=workers, collate_fn=_keep,
                      pin_memory=pin_memory, **kw)


def to_device(batch: dict, device: torch.device) -> dict:
    non_blocking = device.type == "cuda"
    return {k: (v.to(device, non_blocking=non_blocking) if torch.is_tensor(v) else v) for k, v in batch.items()}
