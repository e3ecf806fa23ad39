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
from typing import NamedTuple

from tgm.track import contract as c


@dataclass
class Cell:
    """A success figure: mean (percent) and the std of ``spread`` ("training seeds": over the training seeds'
    means; "repeats": over one policy's evaluation repeats; None: no std, e.g. a single value). ``n``: the values
    the mean is over (every repeat of every training seed); ``repeats`` and ``seeds`` (each training seed's mean)
    when known. Where the per-episode outcomes are known (``outcomes``: one tuple of 0/1 per training seed),
    ``ci`` is their 95% interval (percent; ``cell_interval``) and ``episodes`` their count."""
    mean: float
    std: float | None = None
    n: int = 1
    repeats: tuple[float, ...] = ()
    ci: tuple[float, float] | None = None
    episodes: int | None = None
    outcomes: tuple[tuple[int, ...], ...] = ()
    spread: str | None = None
    seeds: tuple[float, ...] = ()


SEEDS_SPREAD, REPEATS_SPREAD = "training seeds", "repeats"


class Outcome(NamedTuple):
    """One evaluated episode, as the evaluate run's ``outcomes.json`` (or ``episodes.json``) says."""
    train_seed: int
    task: str
    setting: str
    repeat: int
    episode: int | None
    seed: int
    success: bool
    seconds: float | None = None      # the episode's wall time (None in stores from before it was logged)


@dataclass
class EvalResult:
    """One (variant, suite, setting, split), pooled over the training seeds it was evaluated for."""
    variant: str
    suite: str
    setting: str
    split: str
    tasks: dict[str, Cell]
    run_name: str = ""                         # the run of the lowest training seed
    train_seeds: tuple[int, ...] = (c.DEFAULT_TRAIN_SEED,)
    outcomes: tuple[Outcome, ...] = ()         # every episode of every training seed; empty for stores without
    run_names: tuple[str, ...] = ()

    def average(self) -> Cell | None:
        return average_cells(list(self.tasks.values()))

    def paired_outcomes(self) -> dict[int, dict[tuple, bool]]:
        """{train seed: {(task, setting, evaluation seed, occurrence): success}}: the key two variants' episodes
        are paired by (``occurrence`` numbers an evaluation seed met more than once, in (repeat, episode)
        order)."""
        out: dict[int, dict[tuple, bool]] = {}
        for o in sorted(self.outcomes, key=lambda o: (o.train_seed, o.task, o.setting, o.repeat,
                                                        -1 if o.episode is None else o.episode, o.seed)):
            d = out.setdefault(o.train_seed, {})
            k = 0
            while (o.task, o.setting, o.seed, k) in d:
                k += 1
            d[(o.task, o.setting, o.seed, k)] = o.success
        return out


@dataclass
class TrainResult:
    variant: str
    hardware: str | None = None
    wall_time_s: float | None = None
    strategy: str | None = None
    loss: list[tuple[int, float]] = field(default_factory=list)
    elapsed: list[tuple[int, float]] = field(default_factory=list)
    train_success: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    val_success: dict[str, list[tuple[int, float]]] = field(default_factory=dict)   # in-training, validation seeds
    train_seed: int = c.DEFAULT_TRAIN_SEED
    diagnosis: dict[str, str] = field(default_factory=dict)       # task -> Scenario (tags diagnosis/<task>)


@dataclass
class ReplayResult:
    strategy: str
    metrics: dict[str, float]
    temporal_histogram: dict[str, float] = field(default_factory=dict)
    layout_bytes: dict[str, int] = field(default_factory=dict)   # observation bytes in each storage layout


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
    train_runs: dict[tuple[str, int], TrainResult] = field(default_factory=dict)   # (variant, train seed) -> run
    warnings: list[str] = field(default_factory=list)   # e.g. outcomes that disagree with a run's metrics
    provenance: dict = field(default_factory=dict)       # the study run's command, commit, machine, wall time
    task_tags: dict[str, tuple[str, ...]] = field(default_factory=dict)   # task -> its tags (the demos run's)

    def tasks_tagged(self, tag: str) -> list[str]:
        """The study's tasks with ``tag`` (e.g. ``dark_objects``: Table III's), as its demos run logged them."""
        return [t for t, tags in self.task_tags.items() if tag in tags]

    def train_seeds(self, variant: str) -> list[int]:
        return sorted(s for v, s in self.train_runs if v == variant)

    def paired(self, variant: str, suite: str, setting=c.NO_PERTURBATION, split: str = c.TEST_SPLIT,
               reference: str = "full", tasks=None) -> list[tuple[list[int], list[int]]]:
        """The reference's and the variant's 0/1 outcomes on their shared episodes (of ``tasks`` only, when
        given), one (reference, variant) pair of lists per training seed both were evaluated for: paired by
        (train seed, task, setting, evaluation seed). ``setting``: one setting, or a tuple of them pooled per
        training seed. Empty when either has no outcomes."""
        by_seed: dict[int, tuple[list[int], list[int]]] = {}
        for one in ((setting,) if isinstance(setting, str) else tuple(setting)):
            a, b = self.eval(reference, suite, one, split), self.eval(variant, suite, one, split)
            if a is None or b is None:
                continue
            for seed, (x, y) in pair_outcomes(a, b, tasks).items():
                xs, ys = by_seed.setdefault(seed, ([], []))
                xs += x
                ys += y
        return [g for _, g in sorted(by_seed.items()) if g[0]]

    def eval(self, variant: str, suite: str, setting: str = c.NO_PERTURBATION,
             split: str = c.TEST_SPLIT) -> EvalResult | None:
        for e in self.evals:
            if (e.variant, e.suite, e.setting, e.split) == (variant, suite, setting, split):
                return e
        if suite == "colosseum" and setting == c.NO_PERTURBATION:
            # COLOSSEUM's unperturbed "RLBench" column is the RLBench-style suite's run (the same protocol)
            return self.eval(variant, "rlbench", c.NO_PERTURBATION, split)
        return None


def pair_outcomes(a: EvalResult, b: EvalResult, tasks=None) -> dict[int, tuple[list[int], list[int]]]:
    """{train seed: (a's, b's 0/1 outcomes)} on the episodes both have (of ``tasks`` only, when given)."""
    pa, pb = a.paired_outcomes(), b.paired_outcomes()
    out = {}
    for seed in sorted(set(pa) & set(pb)):
        keys = sorted(k for k in set(pa[seed]) & set(pb[seed]) if tasks is None or k[0] in tasks)
        out[seed] = ([int(pa[seed][k]) for k in keys], [int(pb[seed][k]) for k in keys])
    return out


def _std(xs: list[float]) -> float | None:
    if len(xs) < 2:
        return None                     # one value has no spread (never "± 0.0")
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def cell_from_values(values: list[float], spread: str = REPEATS_SPREAD) -> Cell:
    std = _std(values)
    return Cell(sum(values) / len(values), std, len(values), tuple(values), spread=spread if std is not None else None)


def cell_from_seeds(cells: list[Cell]) -> Cell:
    """One evaluation's cell over its training seeds (one cell each): the mean of every repeat, the std over the
    seeds' means (the policies are the unit; repeats of one policy vary less)."""
    values = [x for cl in cells for x in (cl.repeats or (cl.mean,))]
    seeds = tuple(cl.mean for cl in cells)
    std = _std(list(seeds))
    return Cell(sum(values) / len(values), std, len(values), tuple(values), spread=SEEDS_SPREAD, seeds=seeds)


def cell_interval(groups) -> tuple[float, float] | None:
    """The 95% interval (percent) of a cell's episodes, one group of 0/1 outcomes per training seed
    (``tgm.evaluate.stats.success_interval``: Wilson with one seed, Wilson at the design effect of the seed
    variance with several); None without outcomes."""
    from tgm.evaluate.stats import success_interval

    if not groups or not any(len(g) for g in groups):
        return None
    lo, hi = success_interval(groups)
    return (lo, hi)


def with_outcomes(cell: Cell, groups) -> Cell:
    """``cell`` with its per-episode outcomes (one sequence of 0/1 per training seed) and their interval."""
    groups = tuple(tuple(int(bool(x)) for x in g) for g in groups)
    cell.outcomes, cell.episodes, cell.ci = groups, sum(len(g) for g in groups), cell_interval(groups)
    return cell


def average_cells(cells: list[Cell | None]) -> Cell | None:
    """Average over tasks (or settings). The std is over the per-seed averages where every cell has its training
    seeds' means (same count), else over the per-repeat averages where every cell has its repeats (same count),
    else the root mean square of the cells' stds. Any missing cell makes the average missing (an average over a
    different task set would mislead). Where every cell has its outcomes for the same number of training seeds,
    the average's interval is that of their episodes pooled per seed, each cell weighted equally where their
    episode counts differ (``average_interval``)."""
    if not cells or any(c is None for c in cells):
        return None
    n_seed, n_rep = {len(c.seeds) for c in cells}, {len(c.repeats) for c in cells}
    if len(n_seed) == 1 and 0 not in n_seed:
        per_seed = [sum(c.seeds[i] for c in cells) / len(cells) for i in range(n_seed.pop())]
        out = cell_from_seeds([Cell(m) for m in per_seed])
        out.mean, out.n = sum(c.mean for c in cells) / len(cells), min(c.n for c in cells)
    elif len(n_rep) == 1 and 0 not in n_rep:
        per_rep = [sum(c.repeats[i] for c in cells) / len(cells) for i in range(n_rep.pop())]
        out = cell_from_values(per_rep)
    else:
        mean = sum(c.mean for c in cells) / len(cells)
        stds = [c.std for c in cells if c.std is not None]
        spreads = {c.spread for c in cells}
        std = math.sqrt(sum(s * s for s in stds) / len(stds)) if len(stds) == len(cells) else None
        out = Cell(mean, std, min(c.n for c in cells), spread=spreads.pop() if len(spreads) == 1 and std else None)
    n_groups = {len(c.outcomes) for c in cells}
    if len(n_groups) == 1 and 0 not in n_groups:
        k = n_groups.pop()
        if len({tuple(len(g) for g in c.outcomes) for c in cells}) == 1:   # equal counts: pooled = the average
            with_outcomes(out, [tuple(x for c in cells for x in c.outcomes[i]) for i in range(k)])
        else:                    # unequal counts: each cell weighs the same, as in the mean
            from tgm.evaluate.stats import average_interval

            ci = average_interval([c.outcomes for c in cells])
            out.ci = None if any(math.isnan(x) for x in ci) else ci
            out.episodes = sum(len(g) for c in cells for g in c.outcomes)
    return out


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
            n = int(metrics.get(c.success_n_metric(t), 1))
            std = metrics.get(c.success_std_metric(t)) if n > 1 else None
            out[t] = Cell(float(v), std, n, spread=REPEATS_SPREAD if std is not None else None)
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


def _artifact_json(client, run_id: str, name: str):
    """The parsed JSON artifact ``name`` of a run; None where it was not logged."""
    with tempfile.TemporaryDirectory() as d:
        try:
            p = client.download_artifacts(run_id, name, d)
            return json.loads(Path(p).read_text())
        except Exception:  # noqa: BLE001 - not logged (older stores, failed uploads)
            return None


def _outcomes(client, run, train_seed: int) -> list[Outcome]:
    """The per-episode outcomes of an evaluate run: ``outcomes.json``, else (or where it has no episode seconds,
    as in older stores) the records of ``episodes.json``."""
    found = []
    for name in (c.OUTCOMES_ARTIFACT, c.EPISODES_ARTIFACT):
        obj = _artifact_json(client, run.info.run_id, name)
        if obj is not None:
            found = [Outcome(train_seed, o["task"], o["setting"], o["repeat"], o["episode"], o["seed"], o["success"],
                             o["seconds"]) for o in c.parse_outcomes(obj)]
            if all(o.seconds is not None for o in found):
                break
    return found


def _agrees(cell: Cell, outcomes: list[Outcome]) -> bool:
    """Whether the outcomes give the cell's per-repeat rates (where the metrics have them), else its mean."""
    by_rep: dict[int, list[bool]] = {}
    for o in outcomes:
        by_rep.setdefault(o.repeat, []).append(o.success)
    rates = [100.0 * sum(v) / len(v) for _, v in sorted(by_rep.items())]
    if len(cell.repeats) == len(rates):
        return all(abs(a - b) < 1e-6 for a, b in zip(rates, cell.repeats))
    return abs(sum(rates) / len(rates) - cell.mean) < 1e-6


def merge_seeds(per_seed: dict[int, dict[str, Cell]], outcomes: list[Outcome], label: str = "",
                warnings: list[str] | None = None) -> dict[str, Cell]:
    """Per-task cells of one evaluation over its training seeds (``per_seed``: seed -> the cells its metrics
    give): the mean of every repeat of every seed, the std over the seeds' means, and the episodes of every seed
    (one group per seed) for the interval. A task's interval is left out where a seed has no outcomes for it,
    or where the outcomes disagree with the metrics (noted in ``warnings``)."""
    seeds = sorted(per_seed)
    tasks = sorted({t for cells in per_seed.values() for t in cells})
    out: dict[str, Cell] = {}
    for task in tasks:
        cells = [per_seed[s][task] for s in seeds if task in per_seed[s]]
        cell = cells[0] if len(cells) == 1 else cell_from_seeds(cells)
        have = [s for s in seeds if task in per_seed[s]]
        mine = {s: [o for o in outcomes if o.train_seed == s and o.task == task] for s in have}
        if have and all(mine.values()):
            bad = [s for s in have if not _agrees(per_seed[s][task], mine[s])]
            if not bad:
                with_outcomes(cell, [[o.success for o in mine[s]] for s in have])
            elif warnings is not None:
                warnings.append(f"{label} {task}: the episode outcomes of training seed(s) {bad} disagree with "
                                "the run's success metrics; no interval shown")
        out[task] = cell
    return out


def provenance(parent, experiment: str) -> dict:
    """What a reader of the study's results needs to rerun it: the command (from the study run's parameters),
    the commit, the machine, when it started (UTC) and its wall time."""
    import datetime
    import json

    from tgm.track.lineage import GIT_COMMIT_TAG, GIT_DIRTY_TAG

    params, tags = parent.data.params, parent.data.tags

    def values(key: str) -> list:
        try:
            v = json.loads(params.get(key, "[]"))
        except ValueError:
            v = [params[key]]
        return v if isinstance(v, list) else [v]

    cmd = ["tgm", "ablate", "--preset", params.get("preset", "?"), "--experiment", experiment]
    if params.get("variants"):
        cmd += ["--variants", ",".join(values("variants"))]
    if len(values("train_seeds")) > 1:
        cmd += ["--train-seeds", ",".join(map(str, values("train_seeds")))]
    for kv in values("overrides"):
        cmd += ["--set", str(kv)]
    for k in sorted(params):
        if k.startswith("variant_overrides."):
            cmd += [a for kv in values(k) for a in ("--set-variant", f"{k.split('.', 1)[1]}:{kv}")]
    started = parent.info.start_time
    return {"command": cmd, "commit": tags.get(GIT_COMMIT_TAG), "dirty": tags.get(GIT_DIRTY_TAG) == "true",
            "machine": tags.get("machine") or tags.get("hardware"), "runner": tags.get("runner"),
            "started": (datetime.datetime.fromtimestamp(started / 1000, datetime.timezone.utc)
                        .strftime("%Y-%m-%d %H:%M UTC") if started else None),
            "wall_time_s": parent.data.metrics.get("wall_time_s"), "status": parent.info.status}


def load_study(experiment: str, tracking_uri: str | None = None, parent_run_id: str | None = None) -> Study:
    import os

    from tgm.track.mlflow_store import Tracker

    # one artifact download per evaluate run: no progress bar for each on stderr
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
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
    study = Study(experiment, parent.info.run_id, parent.info.run_name, variants, failed=unfinished,
                  provenance=provenance(parent, experiment))
    # stages a rerun took from the stage cache: their cost is in an earlier run's wall time, not this one's
    demos = [r for r in chosen.values() if r.data.tags.get("stage") == "demos"]
    study.task_tags = c.parse_task_tags(demos[0].data.tags) if demos else {}
    study.provenance.update(stages=len(chosen),
                            reused=sum(r.data.tags.get("cached") == "true" for r in chosen.values()))
    # a run's end is its stage's (a reused stage's lies in the run that made it): the stages this study ran
    ends = [r.info.end_time for r in chosen.values() if r.info.end_time and r.data.tags.get("cached") != "true"]
    if ends and parent.info.start_time:    # a study's own report runs before its study run ends
        study.provenance["to_last_stage_s"] = max(0.0, (max(ends) - parent.info.start_time) / 1000)
    evals: dict[tuple, dict[int, object]] = {}        # (variant, suite, setting, split) -> {train seed: run}
    for key in sorted(chosen, key=lambda k: tuple(str(x) for x in k)):
        r = chosen[key]
        stage, variant, suite, setting, split, strategy, train_seed = key
        if stage == "evaluate" and variant and suite:
            evals.setdefault((variant, suite, setting or c.NO_PERTURBATION, split or c.TEST_SPLIT), {})[train_seed] = r
        elif stage == "train" and variant:
            m = r.data.metrics
            tr = TrainResult(variant, hardware=_tag_or_param(r, "hardware"), wall_time_s=m.get(c.WALL_TIME),
                             strategy=_tag_or_param(r, "strategy"), train_seed=train_seed,
                             diagnosis={t: v for k, v in sorted(r.data.tags.items())
                                        if (t := c.parse_diagnosis_tag(k))})
            if c.LOSS in m:
                tr.loss = _history(client, r.info.run_id, c.LOSS)
            if c.ELAPSED in m:
                tr.elapsed = _history(client, r.info.run_id, c.ELAPSED)
            for k in sorted(m):
                if (task := c.parse_train_success_metric(k)) is not None:
                    tr.train_success[task] = _history(client, r.info.run_id, k)
                elif (task := c.parse_val_success_metric(k)) is not None:
                    tr.val_success[task] = _history(client, r.info.run_id, k)
            study.train_runs[(variant, train_seed)] = tr
        elif stage == "replay" and strategy:
            rr = ReplayResult(strategy, dict(sorted(r.data.metrics.items())))
            hist = _artifact_json(client, r.info.run_id, c.HISTOGRAM_ARTIFACT)
            if isinstance(hist, dict):
                rr.temporal_histogram = {str(k): float(v) for k, v in hist.items()}
            manifest = _artifact_json(client, r.info.run_id, c.MANIFEST_ARTIFACT)
            if isinstance(manifest, dict):
                by_layout = manifest.get("storage", {}).get("observation_data_bytes_by_layout", {})
                rr.layout_bytes = {str(k): int(v) for k, v in sorted(by_layout.items())}
            study.replays[strategy if not variant else f"{strategy}-{variant}"] = rr
    for (variant, seed), tr in sorted(study.train_runs.items()):
        study.trains.setdefault(variant, tr)          # the tables' training figures: the lowest training seed
    for (variant, suite, setting, split), by_seed in sorted(evals.items()):
        seeds = sorted(by_seed)
        outcomes = [o for s in seeds for o in _outcomes(client, by_seed[s], s)]
        per_seed = {s: parse_success(by_seed[s].data.metrics) for s in seeds}
        names = tuple(by_seed[s].info.run_name or "" for s in seeds)
        tasks = merge_seeds(per_seed, outcomes, names[0], study.warnings)
        study.evals.append(EvalResult(variant, suite, setting, split, tasks, names[0], tuple(seeds),
                                      tuple(outcomes), names))
    return study
