"""Task-guided point-cloud mixup (Sec. III-C, Eqs. 1-2).

Both mixups concatenate point clouds; they differ in what happens to the target:

* ``intra_task_mixup`` (Eq. 1): samples sharing one instruction; the heatmap targets add,
  H~ = H1 + H2 (renormalised per view when the targets are rendered), a multi-peak target: the second
  sample's target position travels as an ``extra_targets`` entry and ``tgm.model.render.gaussian_heatmaps``
  sums the normalised Gaussians. Rotation, gripper and collision targets stay those of the first sample
  (the stage-2 crop is centred on it).
* ``cross_task_mixup`` (Eq. 2): M samples with distinct instructions; L~ = L1 and H~ = H1: the others are
  distractors, so the model must read the instruction to find the target.

``task_guided_mixup`` draws which one to apply: cross-task with ``cross_task_prob``; otherwise intra-task with
``intra_task_prob``. These defaults (0.5, 0.4, M = 2) come from a public re-implementation, not the paper.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

Sample = dict


def _concat(samples: Sequence[Sample]) -> tuple[np.ndarray, np.ndarray]:
    points = np.concatenate([np.asarray(s["points"], np.float32).reshape(-1, 3) for s in samples])
    rgb = np.concatenate([np.asarray(s["rgb"], np.uint8).reshape(-1, 3) for s in samples])
    return points, rgb


def _targets(s: Sample) -> np.ndarray:
    first = np.asarray(s["action"], np.float32)[None, :3]
    extra = s.get("extra_targets")
    return first if extra is None or len(extra) == 0 else np.concatenate([first, np.asarray(extra, np.float32)])


def intra_task_mixup(first: Sample, second: Sample) -> Sample:
    """Eq. 1: P~ = Concat(P1, P2), H~ = H1 + H2, for two samples with the same instruction."""
    if first["instruction"] != second["instruction"]:
        raise ValueError("intra-task mixup needs two samples that share an instruction")
    points, rgb = _concat([first, second])
    out = dict(first)
    out.update(points=points, rgb=rgb,
               extra_targets=np.concatenate([_targets(first)[1:], _targets(second)]).astype(np.float32),
               mixup="intra_task")
    return out


def cross_task_mixup(samples: Sequence[Sample]) -> Sample:
    """Eq. 2: P~ = Concat(P1, ..., PM), L~ = L1, H~ = H1, for samples whose instructions differ from the first's."""
    first = samples[0]
    if any(s["instruction"] == first["instruction"] for s in samples[1:]):
        raise ValueError("cross-task mixup needs the other samples' instructions to differ from the first's")
    points, rgb = _concat(samples)
    out = dict(first)
    out.update(points=points, rgb=rgb, mixup="cross_task")
    return out


def task_guided_mixup(sample: Sample, rng: np.random.Generator, cfg,
                      same_instruction: Callable[[str], Sample | None],
                      other_instructions: Callable[[str, int], Sequence[Sample]]) -> Sample:
    """Apply at most one mixup to ``sample`` as ``cfg`` (a ``MixupConfig``) says.

    ``same_instruction(instruction)`` returns another sample with that instruction (or None);
    ``other_instructions(instruction, k)`` returns up to k samples with instructions different from it (and from
    each other, if the pool allows). Either mixup is skipped when the pool cannot supply partners.
    """
    if cfg.cross_task and rng.random() < cfg.cross_task_prob:
        partners = list(other_instructions(sample["instruction"], cfg.cross_task_m - 1))
        if partners:
            return cross_task_mixup([sample, *partners])
        return sample
    if cfg.intra_task and rng.random() < cfg.intra_task_prob:
        partner = same_instruction(sample["instruction"])
        if partner is not None:
            return intra_task_mixup(sample, partner)
    return sample


class MixupPool:
    """Partner lookup over an in-memory list of samples, grouped by instruction (what ``task_guided_mixup``
    needs); ``index`` of the sample being mixed is excluded from intra-task partners."""

    def __init__(self, samples: Sequence[Sample], rng: np.random.Generator):
        self.samples = list(samples)
        self.rng = rng
        self.by_instruction: dict[str, list[int]] = {}
        for i, s in enumerate(self.samples):
            self.by_instruction.setdefault(s["instruction"], []).append(i)

    def same_instruction(self, instruction: str, exclude: int | None = None) -> Sample | None:
        idx = [i for i in self.by_instruction.get(instruction, []) if i != exclude]
        return self.samples[int(self.rng.choice(idx))] if idx else None

    def other_instructions(self, instruction: str, k: int) -> list[Sample]:
        others = [t for t in self.by_instruction if t != instruction]
        if not others or k <= 0:
            return []
        chosen = self.rng.choice(len(others), size=min(k, len(others)), replace=False)
        return [self.samples[int(self.rng.choice(self.by_instruction[others[int(c)]]))] for c in chosen]

    def mix(self, index: int, cfg) -> Sample:
        s = self.samples[index]
        return task_guided_mixup(s, self.rng, cfg, lambda ins: self.same_instruction(ins, exclude=index),
                                 self.other_instructions)
