"""Training-curve maths shared by the tables and the figures: the task-averaged in-training success curve (on the
training seeds or the validation seeds), pooled over training seeds, and the wall time at which it reaches a
target."""

from __future__ import annotations

from tgm_reports.study import TrainResult

SPLITS = ("train", "val")


def avg_curve(tr: TrainResult | None, split: str = "train") -> list[tuple[int, float]]:
    """Mean in-training success over tasks (``split``: "train" = training seeds, "val" = validation seeds), at
    the steps where every task was logged."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    by_task = (tr.val_success if split == "val" else tr.train_success) if tr is not None else {}
    return _mean_at_shared_steps([dict(c) for c in by_task.values()])


def seed_curve(trs: list[TrainResult], split: str = "train") -> list[tuple[int, float]]:
    """``avg_curve`` averaged over training seeds (one TrainResult each), at the steps every seed logged."""
    return _mean_at_shared_steps([c for c in (dict(avg_curve(t, split)) for t in trs) if c])


def _mean_at_shared_steps(curves: list[dict[int, float]]) -> list[tuple[int, float]]:
    """The mean of ``curves`` ({step: value} each) at the steps all of them logged."""
    if not curves:
        return []
    steps = sorted(set.intersection(*(set(c) for c in curves)))
    return [(s, sum(c[s] for c in curves) / len(curves)) for s in steps]


def elapsed_at(tr: TrainResult, step: int, last_step: int) -> float | None:
    """Wall seconds at ``step``: interpolated on the logged ``elapsed_s`` curve, else pro rata of the total."""
    if tr.elapsed:
        pts = tr.elapsed
        for (s0, t0), (s1, t1) in zip(pts, pts[1:]):
            if s0 <= step <= s1:
                return t0 + (t1 - t0) * (step - s0) / max(1, s1 - s0)
        if step <= pts[0][0]:
            return pts[0][1] * step / max(1, pts[0][0])
        return pts[-1][1]
    if tr.wall_time_s is not None and last_step > 0:
        return tr.wall_time_s * step / last_step
    return None


def time_to_reach(trs: list[TrainResult], target: float | None, split: str = "train") -> float | None:
    """Wall seconds (mean over the training seeds) until the seed-averaged curve first reaches ``target``;
    None if it never does."""
    curve = seed_curve(trs, split)
    if target is None or not curve:
        return None
    for step, v in curve:
        if v >= target - 1e-9:
            times = [t for t in (elapsed_at(tr, step, curve[-1][0]) for tr in trs) if t is not None]
            return sum(times) / len(times) if times else None
    return None
