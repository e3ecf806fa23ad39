"""The ablation flow: the whole DAG of the study, and the per-stage flows a researcher can run alone.

    demos ──► replay[conventional | optimized] ──► train[variant] ──► evaluate[variant x suite] ──► report

One demo set feeds the conventional replay (for ``baseline``) and the optimized replay (every other variant);
all variants train in parallel on a bounded pool; every trained variant is evaluated on the RLBench-style and
COLOSSEUM-style suites; ``report`` compiles the tables from MLflow. A failed variant does not stop the others:
its cells are marked missing in the report.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from tgm.core.io import state_dir
from tgm_flows.common import (
    cores,
    local_work_dir,
    make_task_runner,
    stage_dir,
    text_cache_path,
    use_embedded_prefect,
)

use_embedded_prefect()

from prefect import flow, get_run_logger  # noqa: E402
from prefect.artifacts import create_markdown_artifact  # noqa: E402
from prefect.runtime import flow_run  # noqa: E402

from tgm.config import policy_config  # noqa: E402
from tgm.data.stage import DEMOS, REPLAY  # noqa: E402
from tgm.evaluate.stage import EVALUATE  # noqa: E402
from tgm_flows.tasks import CACHED, RAN, report_task, submit_stage  # noqa: E402
from tgm_reports.tables import train_split_tasks  # noqa: E402
from tgm.track.contract import STAGES, is_headline, study_run_name, study_success_metric  # noqa: E402
from tgm.train.stage import TRAIN  # noqa: E402


class AblationParameterError(ValueError):
    pass


def check_refresh(refresh) -> set[str]:
    """The stages ``--refresh`` names, each a stage of the study (checked before any server starts)."""
    names = set(refresh or [])
    bad = names - set(STAGES)
    if bad:
        raise AblationParameterError(f"unknown stage(s) to refresh {sorted(bad)}; valid: {list(STAGES)}")
    return names


def check_experiment(experiment: str | None, preset: str) -> str:
    from tgm.config import ConfigError, check_name

    try:
        return check_name(experiment or f"tgm-{preset}", "experiment")
    except ConfigError as e:
        raise AblationParameterError(str(e)) from None


def plan(preset: str, variants=None, tasks=None, seeds=None, overrides=None, variant_overrides=None) -> dict:
    """Validate every parameter and build each variant's config before any work starts.
    ``overrides`` apply to every variant, ``variant_overrides`` ({variant: [key=value, ...]}) to one."""
    from tgm.config import MODEL_VARIANTS, VARIANTS, ConfigError, load_config
    from tgm.sim.tasks import UnknownTaskError, check_tasks

    variants = list(variants or MODEL_VARIANTS)   # the remedy variants run when named (--variants)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise AblationParameterError(f"unknown variant(s) {unknown}; valid variants: {list(VARIANTS)}")
    extra = list(overrides or [])
    try:
        if tasks:
            check_tasks(tasks)
            extra.append(f"demos.tasks={list(tasks)}")
        if seeds is not None:
            extra.append(f"demos.seed={int(seeds)}")
        vo = dict(variant_overrides or {})
        stray = sorted(set(vo) - set(variants))
        if stray:
            raise AblationParameterError(f"overrides for variant(s) {stray} that are not in this study {variants}")
        cfgs = {v: load_config(preset, v, extra + list(vo.get(v, []))) for v in variants}
    except (ConfigError, UnknownTaskError) as e:
        raise AblationParameterError(str(e)) from None
    return cfgs


def check_train_seeds(train_seeds, cfg) -> list[int]:
    """The training seeds of a study: ``--train-seeds``, else the preset's ``train.seeds``, else ``train.seed``."""
    default = cfg.train.seeds or [cfg.train.seed]
    seeds = [int(x) for x in (train_seeds or default)]
    if any(x < 0 for x in seeds) or len(set(seeds)) != len(seeds):
        raise AblationParameterError(f"training seeds must be distinct and >= 0, got {seeds}")
    return seeds


def _task_runner_name() -> str | None:
    """The class of the task runner the stages run on (``ThreadPoolTaskRunner``, ``DaskTaskRunner``)."""
    from prefect.context import FlowRunContext

    ctx = FlowRunContext.get()
    return type(ctx.task_runner).__name__ if ctx is not None and ctx.task_runner is not None else None


def _flow_run_id() -> str | None:
    try:
        return str(flow_run.id) if flow_run.id else None
    except Exception:  # noqa: BLE001
        return None


@flow(name="ablation", log_prints=True)
def ablation(preset: str = "quick", variants: list[str] | None = None, tasks: list[str] | None = None,
             seeds: int | None = None, tracking_uri: str | None = None, experiment: str | None = None,
             runner: str = "local", refresh: list[str] | None = None, overrides: list[str] | None = None,
             variant_overrides: dict[str, list[str]] | None = None, work_dir: str | None = None,
             train_seeds: list[int] | None = None) -> dict:
    """Run (or resume) the study. ``refresh``: stages to recompute (demos, replay, train, evaluate);
    ``train_seeds``: train every variant once per seed (default: the config's ``train.seed``); ``runner``: the
    task runner the stages run on (``make_task_runner``). Values may name environment variables (``${env:NAME}``,
    as ``run_ablation`` passes credentials) instead of holding secrets. A Prefect flow's task runner is fixed when
    it starts, so this flow, the deployments' entrypoint and the CLI's alike, builds it from ``runner`` and runs
    the stages in the ``study`` subflow on it: a deployment run honours every parameter the CLI path does.

    One study at a time writes a work folder and a SQLite store: a second is refused, naming the first. A study
    stopped by Ctrl-C, SIGTERM or an error ends its MLflow runs KILLED or FAILED; one killed outright (kill -9)
    leaves them RUNNING until the next study on the store marks them FAILED."""
    from tgm.core.lock import exclusive
    from tgm.track.mlflow_store import resolve_tracking_uri, store_lock
    from tgm.track.secrets import reveal

    check_refresh(refresh)
    experiment = check_experiment(experiment, preset)
    cfgs = plan(preset, variants, tasks, seeds, reveal(overrides), reveal(variant_overrides))   # fail before work
    n_seeds = len(check_train_seeds(train_seeds, next(iter(cfgs.values()))))
    task_runner = make_task_runner(runner, max_workers=len(cfgs) * n_seeds)
    uri = resolve_tracking_uri(reveal(tracking_uri) or next(iter(cfgs.values())).tracking.uri)
    work = local_work_dir(work_dir) if work_dir else state_dir() / "work"
    with exclusive(work / ".lock", f"the work folder {work}"), store_lock(uri):
        try:   # the subflow's parameters keep the ${env:NAME} references, never the secrets
            return study.with_options(task_runner=task_runner)(
                preset=preset, variants=list(cfgs), tasks=tasks, seeds=seeds, tracking_uri=tracking_uri,
                experiment=experiment, runner=runner, refresh=refresh, overrides=overrides,
                variant_overrides=variant_overrides, work_dir=str(work), train_seeds=train_seeds,
                flow_run_id=_flow_run_id())
        except BaseException as e:
            _end_open_runs(uri, experiment, e)
            raise


@flow(name="study", log_prints=True)
def study(preset: str = "quick", variants: list[str] | None = None, tasks: list[str] | None = None,
          seeds: int | None = None, tracking_uri: str | None = None, experiment: str | None = None,
          runner: str = "local", refresh: list[str] | None = None, overrides: list[str] | None = None,
          variant_overrides: dict[str, list[str]] | None = None, work_dir: str | None = None,
          train_seeds: list[int] | None = None, flow_run_id: str | None = None) -> dict:
    """The stages of ``ablation`` on the task runner it was given (``ablation`` holds the locks);
    ``flow_run_id``: the ``ablation`` flow run the MLflow runs are tagged with."""
    from tgm.track.mlflow_store import resolve_tracking_uri
    from tgm.track.secrets import reveal

    overrides, variant_overrides = reveal(overrides), reveal(variant_overrides)
    cfgs = plan(preset, variants, tasks, seeds, overrides, variant_overrides)
    uri = resolve_tracking_uri(reveal(tracking_uri) or next(iter(cfgs.values())).tracking.uri)
    experiment = check_experiment(experiment, preset)
    work = str(local_work_dir(work_dir)) if work_dir else str(state_dir() / "work")
    try:   # here, inside the subflow's task runner: its shutdown would wait for running stages before ablation sees
        return _study(preset, variants, tasks, seeds, uri, experiment, runner, refresh, overrides, variant_overrides,
                      work, train_seeds, flow_run_id)
    except BaseException as e:
        _end_open_runs(uri, experiment, e)
        raise


def _end_open_runs(uri: str, experiment: str, error: BaseException) -> None:
    """The study stopped early: its parent and child runs still RUNNING end KILLED (a signal) or FAILED."""
    from tgm_flows.common import interrupted
    from tgm.track import Tracker

    signalled = isinstance(error, KeyboardInterrupt) or type(error).__name__ == "TerminationSignal"
    if signalled:
        interrupted()   # the CLI's watchdog: the process ends within seconds whatever Prefect does next
    try:
        Tracker(uri, experiment).end_open_runs("KILLED" if signalled else "FAILED")
    except Exception as e:  # noqa: BLE001 - the store itself may be what failed
        print(f"could not end the study's MLflow runs: {type(e).__name__}: {e}")


def _study(preset, variants, tasks, seeds, tracking_uri, experiment, runner, refresh, overrides,
           variant_overrides, work_dir, train_seeds, flow_run_id) -> dict:
    from tgm.track import Tracker, sync
    from tgm.track.lineage import machine_description
    from tgm.track.mlflow_store import redact_value
    from tgm.track.stages import log_demos, log_evaluate, log_replay, log_report, log_train

    log = get_run_logger()
    t0, t_wall0 = time.perf_counter(), time.time()
    intervals: list[list[float]] = []   # when stages ran, for the orchestration-overhead figure
    cfgs = plan(preset, variants, tasks, seeds, overrides, variant_overrides)
    refresh = check_refresh(refresh)
    work = Path(work_dir)
    any_cfg = next(iter(cfgs.values()))
    seeds_list = check_train_seeds(train_seeds, any_cfg)
    tracker = Tracker(tracking_uri, experiment)
    stale = tracker.fail_stale_runs()   # runs of a study killed outright (kill -9) are not left RUNNING
    if stale:
        log.warning(f"marked {len(stale)} run(s) of a killed study FAILED: {stale}")
    fid = flow_run_id or _flow_run_id()
    study_params = {"preset": preset, "variants": list(cfgs), "tasks": any_cfg.demos.tasks, "train_seeds": seeds_list,
                    "overrides": list(overrides or []), "variant_overrides": dict(variant_overrides or {})}
    parent = tracker.start_parent(study_run_name(preset), params=study_params,
                                  tags={"preset": preset, "prefect_flow_run_id": fid, "runner": runner,
                                        "task_runner": _task_runner_name(), "machine": machine_description()})
    with tracker.system_metrics(parent, interval_s=15.0):   # CPU, memory of the whole study
        isolate = runner == "local"
        status: dict[str, str] = {}   # what each stage instance did in this run: "cached" or "ran"
        failures: dict[str, str] = {}   # stage instances (and tracking calls) that failed

        def out_dir(stage, name: str, key: str) -> Path:
            out = stage_dir(work, stage.name, name, key)
            if stage.name in refresh and out.exists():   # recompute from scratch
                shutil.rmtree(out)
            return out

        def logged(label: str, folder, fn, *args, **kwargs):
            """A tracking call that must not fail the study: the stage's result is on disk either way. A persistent
            failure (after the store's own retries) is recorded in the stage folder (``tracking_error.json``),
            replayed onto this study run by ``tgm report`` (``tgm.track.sync``) or logged anew by the next
            ``tgm ablate``, which logs cached stages too."""
            try:
                out = fn(*args, **kwargs)
            except Exception as e:  # noqa: BLE001
                msg = f"{type(e).__name__}: {redact_value(str(e))}"[:2000]
                log.error(f"{label}: could not log to MLflow ({msg}); recorded in {folder}/{sync.ERROR_FILE}")
                replay = args[2:] if args and args[0] is tracker else ()   # the call's own arguments
                sync.record_failure(folder, label, msg, experiment, parent, fn, replay, kwargs)
                failures[f"tracking/{label}"] = msg
                return None
            sync.clear(folder, label)
            return out

        def finish(label: str, fut):
            manifest, how = fut.result()
            status[label] = how
            intervals.append(manifest.get("stage_interval", [0, 0]))
            return manifest

        # demos: one set for every variant
        base = any_cfg.model_dump(mode="json")
        demos_key = DEMOS.key(base, {})
        demos_dir = out_dir(DEMOS, preset, demos_key)
        demos = finish("demos", submit_stage(DEMOS, base, {}, demos_dir, demos_key, isolate))
        logged("demos", demos_dir, log_demos, tracker, parent, demos, demos_key, fid,
               cached=status["demos"] == CACHED)

        # replays: one per distinct replay configuration; the first of a strategy is named by the strategy,
        # another (a wo_<remedy> variant's) by the strategy and that variant
        replay_of, replay_futs, replay_names, replay_for = {}, {}, {}, {}
        for v, cfg in cfgs.items():
            cfg_json = cfg.model_dump(mode="json")
            key = REPLAY.key(cfg_json, {"demos": demos_dir})
            replay_of[v] = key
            if key not in replay_futs:
                strategy = cfg.replay.strategy
                name = strategy if strategy not in replay_names.values() else f"{strategy}-{v}"
                replay_names[key] = name
                replay_for[key] = None if name == strategy else v
                rdir = out_dir(REPLAY, name, key)
                replay_futs[key] = (rdir, submit_stage(REPLAY, cfg_json, {"demos": demos_dir}, rdir, key, isolate))
        replay_dirs = {}
        for key, (rdir, fut) in replay_futs.items():
            label = f"replay/{replay_names[key]}"
            rm = finish(label, fut)
            replay_dirs[key] = rdir
            logged(label, rdir, log_replay, tracker, parent, rm, key, demos["content_hash"], fid,
                   cached=status[label] == CACHED,
                       name=replay_names[key], variant=replay_for[key])

        # training: every variant on every training seed, in parallel (bounded pool)
        runs = {(v, seed): policy_config(cfg, seed) for v, cfg in cfgs.items() for seed in seeds_list}
        train_futs, train_keys, train_dirs = {}, {}, {}
        text_cache = str(text_cache_path(work))
        for (v, seed), cfg in runs.items():
            cfg_json = cfg.model_dump(mode="json")
            inputs = {"replay": replay_dirs[replay_of[v]]}
            train_keys[v, seed] = TRAIN.key(cfg_json, inputs)
            train_dirs[v, seed] = out_dir(TRAIN, v + _seed_suffix(seed, "-s"), train_keys[v, seed])
            train_futs[v, seed] = submit_stage(TRAIN, cfg_json, inputs, train_dirs[v, seed], train_keys[v, seed],
                                               isolate, text_cache=text_cache)
        # evaluation: each trained policy on both suites; evaluation workers share the cores with the pool
        eval_workers = max(1, cores() // max(1, min(len(runs), cores())))
        eval_futs, train_split = {}, []
        train_runs = {}

        def submit_eval(v, seed, suite, split="test", tasks=None):
            cfg_json = runs[v, seed].model_dump(mode="json")
            inputs = {"policy": train_dirs[v, seed]}
            key = EVALUATE.key(cfg_json, inputs, suite=suite, split=split, tasks=tasks)
            name = f"{v}{_seed_suffix(seed, '-s')}-{suite}" + ("" if split == "test" else f"-{split}")
            folder = out_dir(EVALUATE, name, key)
            return key, folder, submit_stage(EVALUATE, cfg_json, inputs, folder, key, isolate, suite=suite,
                                             split=split, tasks=tasks, workers=eval_workers)

        for (v, seed), fut in train_futs.items():
            label = f"train/{v}" + _seed_suffix(seed)
            fut.wait()
            if not fut.state.is_completed():
                failures[label] = f"train failed: {fut.state.message}"
                log.error(f"{label} failed in training; its cells will be marked missing ({fut.state.message})")
                continue
            tm = finish(label, fut)
            fresh = status[label] == RAN   # a cached policy is registered already: don't add versions
            train_runs[v, seed] = logged(label, train_dirs[v, seed], log_train, tracker, parent, tm,
                                         runs[v, seed].model_dump(mode="json"),
                                            train_keys[v, seed], replay_of[v], fid, cached=not fresh,
                                            register=fresh and seed == seeds_list[0], train_seed=seed)
            # the long COLOSSEUM evaluation first: the pool runs tasks in submission order, and a short one left
            # for last keeps the final minutes from running on one core
            for suite in sorted(cfgs[v].eval.suites, key=lambda s: s != "colosseum"):
                eval_futs[v, seed, suite, "test"] = submit_eval(v, seed, suite)
            dark = train_split_tasks(v, cfgs[v].demos.tasks)
            if dark:   # Table III also reports success on the training seeds
                train_split.append((v, seed, dark))
        # the short training-seed evaluations go last, so the final tasks of the pool are short
        for v, seed, dark in train_split:
            eval_futs[v, seed, "rlbench", "train"] = submit_eval(v, seed, "rlbench", "train", dark)
        per_seed: dict[str, list[float]] = {}
        for (v, seed, suite, split), (key, folder, fut) in eval_futs.items():
            label = f"evaluate/{v}/{suite}" + ("" if split == "test" else f"/{split}") + _seed_suffix(seed)
            fut.wait()
            if not fut.state.is_completed():
                failures[label] = f"evaluate failed: {fut.state.message}"
                log.error(f"{label} failed; its cells will be marked missing")
                continue
            finish(label, fut)
            res = logged(label, folder, log_evaluate, tracker, parent, folder, v, suite, key,
                         train_runs.get((v, seed)), fid, split=split,
                               cached=status[label] == CACHED, train_seed=seed)
            if res is None:   # not logged: the failure is recorded in the stage folder, the stage's result kept
                continue
            if is_headline(suite, split) and res["success_avg"] is not None:   # log_evaluate put it on the train run
                per_seed.setdefault(v, []).append(res["success_avg"])
        success = {v: sum(xs) / len(xs) for v, xs in per_seed.items()}   # mean over training seeds
        if "full" in success:
            try:
                tracker.set_champion(variant="full")
            except LookupError:
                pass
        report_dir = Path(work) / "reports" / experiment
        t_report = time.time()
        written = logged("report", report_dir, report_task, experiment, str(report_dir), tracker.uri, parent) or {}
        intervals.append([t_report, time.time()])
        logged("report/artifacts", report_dir, log_report, tracker, parent, report_dir)
        md = report_dir / "report.md"
        if md.exists():
            create_markdown_artifact(md.read_text()[:200_000], key=f"tgm-report-{preset}".replace("_", "-"),
                                     description=f"TGM-VLA ablation ({preset})")
        wall = time.perf_counter() - t0
        stage_s = _union_seconds(intervals, t_wall0)
        overhead = {"stage_time_s": stage_s, "orchestration_share": max(0.0, 1 - stage_s / wall) if wall else 0.0}
        tracker.log_metrics(parent, {"wall_time_s": wall, **overhead, **{study_success_metric(v): s for v, s in success.items()
                                                              if s is not None}})
        tracker.set_tags(parent, {"failures": "; ".join(f"{k}: {m}" for k, m in failures.items())[:4000] or "none"})
        lost = [k for k in failures if not k.startswith("tracking/")]   # a tracking failure loses no result
        tracker.end(parent, "FAILED" if lost and len(lost) >= len(runs) else "FINISHED")
        print(f"ablation {preset}: {len(cfgs)} variants, success {success}, report in {report_dir} "
              f"({wall:.0f} s)")
        return {"parent_run_id": parent, "experiment": experiment, "success": success, "failures": failures,
                "stages": status, **overhead,
                "report_dir": str(report_dir), "files": {k: str(p) for k, p in written.items()}, "wall_time_s": wall,
                "tracking_uri": redact_value(tracker.uri)}


def _seed_suffix(seed: int, sep: str = "/seed") -> str:
    """Names of the first training seed's stages stay as with one seed; later seeds add ``/seed<k>``."""
    return "" if seed == 0 else f"{sep}{seed}"


def _union_seconds(intervals, since: float) -> float:
    """Seconds of wall clock (after ``since``) during which at least one stage was running."""
    spans = sorted((max(a, since), b) for a, b in intervals if b > since)
    total, end = 0.0, since
    for a, b in spans:
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def run_ablation(preset: str = "quick", variants=None, tasks=None, seeds=None, tracking_uri=None, experiment=None,
                 runner: str = "local", refresh=None, overrides=None, variant_overrides=None, work_dir=None,
                 train_seeds=None) -> dict:
    """Validate, then run the flow on the chosen task runner (the CLI's ``tgm ablate``). Everything that can be
    refused is refused before Prefect's server starts: parameters, a busy work folder or store, a tracking server
    that does not answer. Credentials (URI userinfo, secret-looking ``--set`` values) reach the flow's parameters
    only as ``${env:NAME}`` references (``tgm.track.secrets``), never in plain text."""
    from tgm.core.lock import exclusive
    from tgm.track.mlflow_store import check_server, check_uri, default_tracking_uri, resolve_tracking_uri, store_lock
    from tgm.track.secrets import hide, hide_overrides

    cfgs = plan(preset, variants, tasks, seeds, overrides, variant_overrides)   # fail before any work
    n_seeds = len(check_train_seeds(train_seeds, next(iter(cfgs.values()))))
    check_refresh(refresh)
    check_experiment(experiment, preset)
    make_task_runner(runner, max_workers=len(cfgs) * n_seeds)   # a bad runner fails here
    uri = resolve_tracking_uri(tracking_uri or next(iter(cfgs.values())).tracking.uri)
    check_uri(uri, default=uri == default_tracking_uri())
    check_server(uri)
    work = local_work_dir(work_dir) if work_dir else state_dir() / "work"
    with exclusive(work / ".lock", f"the work folder {work}"), store_lock(uri):
        return ablation(
            preset=preset, variants=list(cfgs), tasks=tasks, seeds=seeds, tracking_uri=hide(tracking_uri),
            experiment=experiment, runner=runner, refresh=refresh, overrides=hide_overrides(overrides),
            variant_overrides={v: hide_overrides(o) for v, o in (variant_overrides or {}).items()} or None,
            work_dir=work_dir, train_seeds=train_seeds)


@flow(name="report", log_prints=True)
def report(experiment: str = "tgm-quick", out_dir: str | None = None, tracking_uri: str | None = None,
           parent_run_id: str | None = None) -> dict:
    """Regenerate every table and plot of a study from the tracking store alone (by default its newest finished
    study)."""
    from tgm.track.secrets import reveal

    experiment = check_experiment(experiment, "")
    tracking_uri = reveal(tracking_uri)
    out = out_dir or str(state_dir() / "work" / "reports" / experiment)
    written = report_task(experiment, out, tracking_uri, parent_run_id)
    return {k: str(v) for k, v in written.items()}
