"""Scenario A/B/C diagnosis of training success curves (TGM-VLA Sec. III-A).

* **Scenario A - erroneous samples**: a persistent decline of the training success rate: the smoothed curve
  falls by at least ``decline`` from its peak and stays down (the last ``tail`` fraction of the curve is all
  below ``peak - decline / 2``, with a non-positive trend over the second half). Remedy: data cleaning.
* **Scenario B - ineffective keyframes**: the overall curve is steady (no Scenario A) while one or more
  variations sit at zero (their final success <= ``zero_tol``) although the task as a whole succeeds
  (overall final >= ``min_overall``). Remedy: respecify the keyframes.
* **Scenario C - generalisation**: training is stable and high (final >= ``min_train``, no A or B) but the
  held-out success is lower by at least ``gap``. Remedy: improve generalisation (augmentation, mixup, model).
  The held-out success is the final of the validation-seed curve (``validation_curves``, the in-training checks
  on ``tgm.sim.seeds.val_seed`` seeds) or a given ``test_success``; never the test seeds of the reported tables
  during training.
* **healthy**: none of the above. ``insufficient_data`` when a curve has fewer than ``min_points`` points.

Precedence: A, then B, then C. Each result carries the numbers that decided it (``evidence``).
Curves are sequences of success rates in [0, 1] (evenly spaced checks) or ``(steps, values)`` pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

SCENARIO_A, SCENARIO_B, SCENARIO_C, HEALTHY, INSUFFICIENT = "A", "B", "C", "healthy", "insufficient_data"
REMEDIES = {
    SCENARIO_A: "erroneous samples: clean the replay (motion-saliency filter, IK retreat, via-points, clearance)",
    SCENARIO_B: "ineffective keyframes: respecify keyframes for the failing variations (via-points, curvature peaks)",
    SCENARIO_C: "generalisation gap: sampling is effective; improve generalisation (augmentation, mixup, model)",
    HEALTHY: "none",
    INSUFFICIENT: "record more success checks",
}


@dataclass(frozen=True)
class DiagnosticsConfig:
    smooth: int = 3            # centred moving-average window (points) before peak / final statistics
    final_window: float = 0.2  # fraction of the curve (at least 1 point) whose mean is the "final" success
    decline: float = 0.2       # Scenario A: peak - final at least this
    tail: float = 0.3          # Scenario A: the last fraction of the smoothed curve stays below peak - decline/2
    zero_tol: float = 0.05     # Scenario B: a variation is "at zero" when its final success is at most this
    min_overall: float = 0.3   # Scenario B: overall final success at least this ("steady overall")
    min_train: float = 0.5     # Scenario C: training final success at least this
    gap: float = 0.2           # Scenario C: train final - test at least this
    min_points: int = 3


@dataclass
class TaskDiagnosis:
    task: str
    scenario: str
    remedy: str
    evidence: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _values(curve) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(curve, Mapping):
        steps, vals = np.asarray(list(curve.keys()), float), np.asarray(list(curve.values()), float)
        order = np.argsort(steps)
        return steps[order], vals[order]
    if isinstance(curve, tuple) and len(curve) == 2 and np.ndim(curve[0]) == 1 and np.ndim(curve[1]) == 1 \
            and len(curve[0]) == len(curve[1]):
        return np.asarray(curve[0], float), np.asarray(curve[1], float)
    v = np.asarray(curve, float).reshape(-1)
    return np.arange(v.size, dtype=float), v


def _smooth(v: np.ndarray, w: int) -> np.ndarray:
    """Centred moving average over ``w`` points (the window shrinks at the ends)."""
    if w <= 1 or v.size < 2:
        return v.copy()
    lo, hi = (w - 1) // 2, w // 2
    return np.array([v[max(0, i - lo):i + hi + 1].mean() for i in range(v.size)])


def _final(v: np.ndarray, frac: float) -> float:
    n = max(1, int(round(frac * v.size)))
    return float(v[-n:].mean())


def curve_stats(curve, cfg: DiagnosticsConfig = DiagnosticsConfig()) -> dict:
    steps, v = _values(curve)
    s = _smooth(v, cfg.smooth)
    peak_i = int(np.argmax(s))
    half = v.size // 2
    slope = float(np.polyfit(steps[half:], v[half:], 1)[0]) if v.size - half >= 2 else 0.0
    span = float(steps[-1] - steps[0]) if v.size > 1 else 1.0
    tail_n = max(1, int(round(cfg.tail * s.size)))
    return {"points": int(v.size), "peak": round(float(s[peak_i]), 4), "peak_step": float(steps[peak_i]),
            "final": round(_final(v, cfg.final_window), 4), "min": round(float(v.min()), 4),
            "decline": round(float(s[peak_i]) - _final(v, cfg.final_window), 4),
            "tail_max": round(float(s[-tail_n:].max()), 4),
            "slope_second_half_per_run": round(slope * span, 4), "std_second_half": round(float(v[half:].std()), 4)}


def diagnose_task(task: str, curve, variation_curves: Mapping | None = None, test_success: float | None = None,
                  cfg: DiagnosticsConfig = DiagnosticsConfig(), validation_curve=None) -> TaskDiagnosis:
    """``validation_curve``: the task's success on validation seeds at the same checks; its final is the held-out
    success of Scenario C (unless ``test_success`` is given)."""
    _, v = _values(curve)
    if v.size < cfg.min_points:
        return TaskDiagnosis(task, INSUFFICIENT, REMEDIES[INSUFFICIENT], {"points": int(v.size)})
    st = curve_stats(curve, cfg)
    ev: dict = {"train": st, "thresholds": asdict(cfg)}
    if validation_curve is not None and _values(validation_curve)[1].size:
        ev["validation"] = curve_stats(validation_curve, cfg)
        if test_success is None:
            test_success = ev["validation"]["final"]
            ev["held_out"] = "val"
    elif test_success is not None:
        ev["held_out"] = "given"
    persistent = (st["decline"] >= cfg.decline and st["tail_max"] < st["peak"] - cfg.decline / 2
                  and st["slope_second_half_per_run"] <= 0.0)
    if persistent:
        return TaskDiagnosis(task, SCENARIO_A, REMEDIES[SCENARIO_A], ev)
    if variation_curves:
        finals = {str(k): round(_final(_values(c)[1], cfg.final_window), 4) for k, c in variation_curves.items()}
        zeros = sorted(k for k, f in finals.items() if f <= cfg.zero_tol)
        ev["variations_final"] = finals
        ev["variations_at_zero"] = zeros
        if zeros and len(zeros) < len(finals) and st["final"] >= cfg.min_overall:
            return TaskDiagnosis(task, SCENARIO_B, REMEDIES[SCENARIO_B], ev)
    if test_success is not None:
        gap = st["final"] - float(test_success)
        ev["test"] = round(float(test_success), 4)
        ev["gap"] = round(gap, 4)
        if st["final"] >= cfg.min_train and gap >= cfg.gap:
            return TaskDiagnosis(task, SCENARIO_C, REMEDIES[SCENARIO_C], ev)
    return TaskDiagnosis(task, HEALTHY, REMEDIES[HEALTHY], ev)


def diagnose(curves: Mapping[str, Sequence[float]], variation_curves: Mapping[str, Mapping] | None = None,
             test_success: Mapping[str, float] | None = None, cfg: DiagnosticsConfig = DiagnosticsConfig(),
             validation_curves: Mapping[str, Sequence[float]] | None = None) -> dict[str, TaskDiagnosis]:
    """Classify every task of ``curves`` (task -> training success curve); ``variation_curves``: task ->
    variation -> curve; ``test_success``: task -> held-out success rate; ``validation_curves``: task -> success
    curve on validation seeds (its final is the held-out success where ``test_success`` has none)."""
    variation_curves = variation_curves or {}
    test_success = test_success or {}
    validation_curves = validation_curves or {}
    return {t: diagnose_task(t, c, variation_curves.get(t), test_success.get(t), cfg, validation_curves.get(t))
            for t, c in curves.items()}


def diagnosis_rows(result: Mapping) -> list[dict]:
    """JSON-able rows (task, scenario, points, peak, final, decline, zero variations, held-out success and split,
    gap, remedy), one per task, from ``diagnose``'s result or its ``asdict`` form (a training manifest's
    ``diagnosis``)."""
    rows = []
    for t, d in result.items():
        d = d if isinstance(d, Mapping) else asdict(d)
        ev = d.get("evidence", {})
        tr = ev.get("train", {})
        rows.append({"task": t, "scenario": d["scenario"], "points": tr.get("points", ev.get("points")),
                     "peak": tr.get("peak"), "final": tr.get("final"), "decline": tr.get("decline"),
                     "variations_at_zero": ev.get("variations_at_zero", []), "held_out": ev.get("test"),
                     "held_out_split": ev.get("held_out"), "gap": ev.get("gap"), "remedy": d["remedy"]})
    return rows


def diagnosis_table(result: Mapping[str, TaskDiagnosis]) -> list[dict]:
    """JSON-able rows (task, scenario, peak, final, decline, zero variations, test, gap) for logging."""
    rows = []
    for t, d in result.items():
        tr = d.evidence.get("train", {})
        rows.append({"task": t, "scenario": d.scenario, "peak": tr.get("peak"), "final": tr.get("final"),
                     "decline": tr.get("decline"), "variations_at_zero": d.evidence.get("variations_at_zero", []),
                     "test": d.evidence.get("test"), "gap": d.evidence.get("gap"), "remedy": d.remedy})
    return rows


__all__ = ["DiagnosticsConfig", "TaskDiagnosis", "diagnose", "diagnose_task", "curve_stats", "diagnosis_table",
           "diagnosis_rows",
           "SCENARIO_A", "SCENARIO_B", "SCENARIO_C", "HEALTHY", "INSUFFICIENT", "REMEDIES"]
