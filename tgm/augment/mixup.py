"""Task-guided point-cloud mixup (Sec. III-C, Eqs. 1-2).

Both mixups concatenate point clouds; they differ in what happens to the target:

* ``intra_task_mixup`` (Eq. 1): samples sharing one instruction; the heatmap targets add,
  H~ = H1 + H2 (renormalised per view when the targets are rendered), a multi-peak target: the second
  sample's target position travels as an ``extra_targets`` entry and ``tgm.model.render.gaussian_heatmaps``
  sums the normalised Gaussians. Rotation, gripper and collision targets stay those of the first sample
  (the stage-2 crop is centred on it).
* ``cross_task_mixup`` (Eq. 2): M samples with distinct instructions; L~ = L1 and H~ = H1: the others are
  distractors, so the model must read the instruction to find the target.

``task_guided_mixup`` draws the two independently: intra-task with ``intra_task_prob`` and cross-task with
``cross_task_prob``, so switching one off (the w/o ITM and w/o CTM ablations) leaves the other's per-sample rate
unchanged. A sample that draws both gets both: its same-goal partner is concatenated first (Eq. 1, the two
targets), then the M - 1 distractors of other tasks (Eq. 2, no targets on them), so the result has the intra
target pair among distractors. (A public re-implementation draws cross-task first and intra-task only when
cross-task was not drawn, which makes w/o CTM raise ITM's rate from (1 - p_cross) p_intra to p_intra.) The rates
(``MixupConfig``) are not the paper's: it gives none; ``docs/decisions.md`` has the values' evidence. Training
records the measured rate of each in its manifest (``mixup_rates``): below the configured one where the pool
cannot supply partners.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from tgm.core.types import MASK_ROBOT

Sample = dict


def robot_bits(sample: Sample) -> np.ndarray:
    """uint8 [N] the sample's label bits with only ``MASK_ROBOT`` kept (zeros where it has no mask): what a scene
    mixed in as a distractor carries, whose named object is not the instruction's."""
    n = len(np.asarray(sample["points"]).reshape(-1, 3))
    sem = sample.get("semantic")
    return np.zeros(n, np.uint8) if sem is None else (np.asarray(sem, np.uint8) & MASK_ROBOT)


def _concat(samples: Sequence[Sample], named: Sequence[bool]) -> dict:
    """Concatenated points and colours; the label bits kept for the samples ``named`` marks (the ones whose
    instruction the mix keeps), only the robot's for the others (``robot_bits``)."""
    points = np.concatenate([np.asarray(s["points"], np.float32).reshape(-1, 3) for s in samples])
    rgb = np.concatenate([np.asarray(s["rgb"], np.uint8).reshape(-1, 3) for s in samples])
    out = {"points": points, "rgb": rgb}
    if any(s.get("semantic") is not None for s in samples):
        out["semantic"] = np.concatenate([
            np.asarray(s["semantic"], np.uint8) if keep and s.get("semantic") is not None else robot_bits(s)
            for s, keep in zip(samples, named)])
    return out


def _targets(s: Sample) -> np.ndarray:
    first = np.asarray(s["action"], np.float32)[None, :3]
    extra = s.get("extra_targets")
    return first if extra is None or len(extra) == 0 else np.concatenate([first, np.asarray(extra, np.float32)])


def intra_task_mixup(first: Sample, second: Sample) -> Sample:
    """Eq. 1: P~ = Concat(P1, P2), H~ = H1 + H2, for two samples with the same instruction (``goal_key``)."""
    if goal_key(first) != goal_key(second):
        raise ValueError("intra-task mixup needs two samples that share an instruction")
    out = dict(first)
    out.update(_concat([first, second], [True, True]),
               scene_colors=sorted(set(first.get("scene_colors") or []) | set(second.get("scene_colors") or [])),
               extra_targets=np.concatenate([_targets(first)[1:], _targets(second)]).astype(np.float32),
               mixup="intra_task")
    return out


def cross_task_mixup(samples: Sequence[Sample]) -> Sample:
    """Eq. 2: P~ = Concat(P1, ..., PM), L~ = L1, H~ = H1, for samples whose instructions differ from the first's."""
    first = samples[0]
    if any(s["instruction"] == first["instruction"] for s in samples[1:]):
        raise ValueError("cross-task mixup needs the other samples' instructions to differ from the first's")
    out = dict(first)
    out.update(_concat(samples, [True] + [False] * (len(samples) - 1)),
               mixup="+".join([*applied_mixups(first), "cross_task"]))
    return out


def applied_mixups(sample: Sample) -> list[str]:
    """The mixups a sample went through, in order: [], ["intra_task"], ["cross_task"] or both."""
    return [m for m in str(sample.get("mixup") or "").split("+") if m]


def task_guided_mixup(sample: Sample, rng: np.random.Generator, cfg,
                      intra_partner: Callable[[Sample], Sample | None],
                      cross_partners: Callable[[Sample, int], Sequence[Sample]]) -> Sample:
    """Apply intra-task mixup with ``cfg.intra_task_prob`` and, independently, cross-task mixup with
    ``cfg.cross_task_prob`` (``cfg`` a ``MixupConfig``); both when both are drawn (intra partner, then distractors).

    Both uniforms are drawn for every sample whatever the switches say, so turning one mixup off changes neither
    the other's rate nor its per-sample draw. ``intra_partner(sample)`` returns another sample with the same goal
    (or None); ``cross_partners(sample, k)`` returns up to k samples of other tasks (distinct from each other, if
    the pool allows); each is called only for a mixup that was drawn, and that mixup is skipped when the pool
    cannot supply partners.
    """
    u_intra, u_cross = rng.random(2)
    out = sample
    if cfg.intra_task and u_intra < cfg.intra_task_prob:
        partner = intra_partner(sample)
        if partner is not None:
            out = intra_task_mixup(sample, partner)
    if cfg.cross_task and u_cross < cfg.cross_task_prob:
        partners = list(cross_partners(sample, cfg.cross_task_m - 1))
        if partners:
            out = cross_task_mixup([out, *partners])
    return out


def goal_key(s: Sample) -> tuple:
    """What an instruction asks for: (task, variation) when the sample knows them (paraphrases of one variation
    ask for the same thing), else the instruction text."""
    if "variation" in s and s.get("task"):
        return (s["task"], int(s["variation"]))
    return ("", s["instruction"])


class MixupPool:
    """Partner lookup over an in-memory list of samples (what ``task_guided_mixup`` needs).

    Intra-task partners share the sample's goal (``goal_key``: same task and variation, so the same instruction
    up to paraphrase) and, where the pool has one, the same keyframe step, so both peaks of the target are the
    same kind of action; the sample itself is never its own partner. Cross-task partners come from *other tasks*
    (the paper's "distinct task instructions"): a partner of the same task but another variation or paraphrase
    would put an equally valid object into the scene with no target on it, a contradictory label. With a
    single task in the pool, cross-task mixup has no partners and is skipped.
    """

    def __init__(self, samples: Sequence[Sample], rng: np.random.Generator):
        self.samples = list(samples)
        self.rng = rng
        self.by_goal: dict[tuple, list[int]] = {}
        self.by_goal_step: dict[tuple, list[int]] = {}
        self.by_task: dict[str, list[int]] = {}
        for i, s in enumerate(self.samples):
            g = goal_key(s)
            self.by_goal.setdefault(g, []).append(i)
            self.by_goal_step.setdefault((g, s.get("step")), []).append(i)
            self.by_task.setdefault(str(s.get("task", "")), []).append(i)

    def intra_partner(self, sample: Sample, exclude: int | None = None) -> Sample | None:
        g = goal_key(sample)
        for idx in (self.by_goal_step.get((g, sample.get("step")), []), self.by_goal.get(g, [])):
            idx = [i for i in idx if i != exclude]
            if idx:
                return self.samples[int(self.rng.choice(idx))]
        return None

    def cross_partners(self, sample: Sample, k: int) -> list[Sample]:
        task = str(sample.get("task", ""))
        others = [t for t in self.by_task if t != task]
        if not others or k <= 0:
            return []
        chosen = self.rng.choice(len(others), size=min(k, len(others)), replace=False)
        return [self.samples[int(self.rng.choice(self.by_task[others[int(c)]]))] for c in chosen]

    def mix(self, index: int, cfg) -> Sample:
        s = self.samples[index]
        return task_guided_mixup(s, self.rng, cfg, lambda smp: self.intra_partner(smp, exclude=index),
                                 self.cross_partners)
