"""Read one study (a parent run and its descendants) out of MLflow into plain Python data.

Everything the reports show comes from here, so any tracking server holding the runs regenerates the tables.
The names it parses are built and parsed in ``tgm.track.contract``.
"""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from tgm.track import contract as c


@dataclass
class Cell:
    """A success figure: mean and std (percent) over ``n`` repeats; ``repeats`` when the raw values are known."""
    mean: float
    std: float | None = None
    n: int = 1
    repeats: tuple[float, ...] = ()


@dataclass
class EvalResult:
    variant: str
    suite: str
    setting: str
    split: str
    tasks: dict[str, Cell]
    run_name: str = ""

    def average(self) -> Cell | None:
        return average_cells(list(self.tasks.values()))


@dataclass
class TrainResult:
    variant: str
    hardware: str | None = None
    wall_time_s: float | None = None
    strategy: str | None = None
    loss: list[tuple[int, float]] = field(default_factory=list)
    elapsed: list[tuple[int, float]] = field(default_factory=list)
    train_success: dict[str, list[tuple[int, float]]] = field(default_factory=dict)


@dataclass
class ReplayResult:
    strategy: str
    metrics: dict[str, float]
    temporal_histogram: dict[str, float] = field(default_factory=dict)


@dataclass
class Study:
    experiment: str
    parent_id: str | None
    parent_name: str | None
    variants: list[str]                      # every variant with a run, finished or not (failed -> missing cells)
    evals: list[EvalResult] = field(default_factory=list)
    trains: dict[str, TrainResult] = field(default_factory=dict)
    replays: dict[str, ReplayResult] = field(default_factory=dict)
    failed: list[str] = field(default_factory=list)     # names of runs that did not finish

    def eval(self, variant: str, suite: str, setting: str = c.NO_PERTURBATION,
             split: str = c.TEST_SPLIT) -> EvalResult | None:
        for e in self.evals:
            if (e.variant, e.suite, e.setting, e.split) == (variant, suite, setting, split):
                return e
        if suite == "colosseum" and setting == c.NO_PERTURBATION:
            # COLOSSEUM's unperturbed "RLBench" column is the RLBench-style suite's run (the same protocol)
            return self.eval(variant, "rlbench", c.NO_PERTURBATION, split)
        return None


def _std(xs: list[float]) -> float:
    if len(xs) < 2:
        return 0.0
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def cell_from_values(values: list[float]) -> Cell:
    return Cell(sum(values) / len(values), _std(values), len(values), tuple(values))


def average_cells(cells: list[Cell | None]) -> Cell | None:
    """Average over tasks (or settings). With the raw repeats of every cell (same count), the std is taken
    over the per-repeat averages; otherwise it is the root mean square of the cells' stds. Any missing cell
    makes the average missing (an average over a different task set would mislead)."""
    if not cells or any(c is None for c in cells):
        return None
    n_rep = {len(c.repeats) for c in cells}
    if len(n_rep) == 1 and 0 not in n_rep:
        per_rep = [sum(c.repeats[i] for c in cells) / len(cells) for i in range(n_rep.pop())]
        return cell_from_values(per_rep)
    mean = sum(c.mean for c in cells) / len(cells)
    stds = [c.std for c in cells if c.std is not None]
    std = math.sqrt(sum(s * s for s in stds) / len(stds)) if len(stds) == len(cells) else None
    return Cell(mean, std, min(c.n for c in cells))


def parse_success(metrics: dict[str, float]) -> dict[str, Cell]:
    """Per-task cells from an evaluate run's metrics: per-repeat values if logged, else the summary forms."""
    reps: dict[str, dict[int, float]] = {}
    out: dict[str, Cell] = {}
    for k, v in metrics.items():
        if parsed := c.parse_success_metric(k):
            task, repeat = parsed
            reps.setdefault(task, {})[repeat] = float(v)
    for task, d in reps.items():
        out[task] = cell_from_values([d[r] for r in sorted(d)])
    for k, v in metrics.items():
        if (t := c.parse_success_mean_metric(k)) and t not in out:
            out[t] = Cell(float(v), metrics.get(c.success_std_metric(t)), int(metrics.get(c.success_n_metric(t), 1)))
        elif (t := c.parse_single_success_metric(k)) and t not in out:
            out[t] = Cell(float(v), None, 1, (float(v),))
    return dict(sorted(out.items()))


def _history(client, run_id: str, key: str) -> list[tuple[int, float]]:
    hist = client.get_metric_history(run_id, key)
    by_step: dict[int, float] = {}
    for m in sorted(hist, key=lambda m: (m.step, m.timestamp)):
        by_step[int(m.step)] = float(m.value)       # a re-logged step keeps its latest value
    return sorted(by_step.items())


def _tag_or_param(run, key: str) -> str | None:
    return run.data.tags.get(key) or run.data.params.get(key)


def load_study(experiment: str, tracking_uri: str | None = None, parent_run_id: str | None = None) -> Study:
    from tgm.track.mlflow_store import Tracker

    tracker = Tracker(tracking_uri, experiment, create=False)
    client = tracker.client
    if parent_run_id:
        parent = client.get_run(parent_run_id)
    else:
        parent = tracker.latest_parent()
        if parent is None:
            raise LookupError(f"experiment {experiment!r} has no study run (tag stage={c.PARENT_STAGE})")
    runs, frontier = [], [parent.info.run_id]
    while frontier:                                   # every descendant, however deep the nesting
        kids = []
        for pid in frontier:
            kids.extend(tracker.find_runs(parent_id=pid))
        runs.extend(kids)
        frontier = [r.info.run_id for r in kids]

    # one run per stage instance: the latest FINISHED one (a retried stage leaves a FAILED run behind)
    runs.sort(key=lambda r: (r.info.start_time or 0, r.info.run_id))
    variants: list[str] = []
    chosen: dict[tuple, object] = {}
    failed = []
    for r in runs:
        key = c.instance_key(r.data.tags)
        stage, variant = key[0], key[1]
        if variant and stage in ("train", "evaluate") and variant not in variants:
            variants.append(variant)
        if r.info.status != "FINISHED":
            failed.append((key, r.info.run_name or r.info.run_id))
            continue
        chosen[key] = r
    unfinished = sorted({name for key, name in failed if key not in chosen})   # retried successfully: not listed
    study = Study(experiment, parent.info.run_id, parent.info.run_name, variants, failed=unfinished)
    for key in sorted(chosen, key=lambda k: tuple(str(x) for x in k)):
        r = chosen[key]
        stage, variant, suite, setting, split, strategy = key
        if stage == "evaluate" and variant and suite:
            study.evals.append(EvalResult(variant, suite, setting or c.NO_PERTURBATION, split or c.TEST_SPLIT,
                                          parse_success(r.data.metrics), r.info.run_name or ""))
        elif stage == "train" and variant:
            m = r.data.metrics
            tr = TrainResult(variant, hardware=_tag_or_param(r, "hardware"), wall_time_s=m.get(c.WALL_TIME),
                             strategy=_tag_or_param(r, "strategy"))
            if c.LOSS in m:
                tr.loss = _history(client, r.info.run_id, c.LOSS)
            if c.ELAPSED in m:
                tr.elapsed = _history(client, r.info.run_id, c.ELAPSED)
            for k in sorted(m):
                if (task := c.parse_train_success_metric(k)) is not None:
                    tr.train_success[task] = _history(client, r.info.run_id, k)
            study.trains[variant] = tr
        elif stage == "replay" and strategy:
            rr = ReplayResult(strategy, dict(sorted(r.data.metrics.items())))
            with tempfile.TemporaryDirectory() as d:
                try:
                    p = client.download_artifacts(r.info.run_id, c.HISTOGRAM_ARTIFACT, d)
                    rr.temporal_histogram = {str(k): float(v) for k, v in json.loads(Path(p).read_text()).items()}
                except Exception:  # noqa: BLE001 - no histogram logged
                    pass
            study.replays[strategy] = rr
    return study
