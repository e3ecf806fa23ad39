"""Training-curve maths shared by the tables and the figures: the task-averaged train-success curve and the
wall time at which it reaches a target."""

from __future__ import annotations

from tgm.reports.study import TrainResult


def avg_curve(tr: TrainResult | None) -> list[tuple[int, float]]:
    """Mean train success over tasks, at the steps where every task was logged."""
    if tr is None or not tr.train_success:
        return []
    curves = [dict(c) for c in tr.train_success.values()]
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


def time_to_reach(tr: TrainResult | None, target: float | None) -> float | None:
    """Wall seconds until the task-averaged curve first reaches ``target``; None if it never does."""
    curve = avg_curve(tr)
    if target is None or not curve:
        return None
    for step, v in curve:
        if v >= target - 1e-9:
            return elapsed_at(tr, step, curve[-1][0])
    return None
