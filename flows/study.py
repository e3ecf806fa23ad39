"""A study's run: the planned stage calls (``tgm_flows.plan``) submitted by one runner, each stage's manifest
logged onto the study's MLflow run, the champion chosen and the study's metrics logged.

One demo set feeds every variant's replay; all variants train in parallel on a bounded pool; every trained
variant is evaluated on its suites; ``report`` compiles the tables from MLflow. A failed variant does not stop
the others: its cells are marked missing in the report.
"""

from __future__ import annotations

import shutil
import time
from prefect import get_run_logger
from prefect.artifacts import create_markdown_artifact

from tgm.track import Tracker, sync
from tgm.track.contract import is_headline, study_run_name, study_success_metric
from tgm.track.sync import TrackingCall
from tgm_flows import plan
from tgm_flows.plan import StageCall
from tgm_flows.spec import StudySpec
from tgm_flows.tasks import CACHED, RAN, report_task, submit_call


class StudyRun:
    """The runner of one study: submits stage calls, records what each did (``status``: cached or ran), when it
    ran (``intervals``) and what failed (``failures``); logs onto the study run ``parent`` without ever failing
    the study for a tracking call (``logged``)."""

    def __init__(self, spec: StudySpec, tracker: Tracker, parent: str, flow_run_id: str | None):
        self.spec, self.tracker, self.parent, self.flow_run_id = spec, tracker, parent, flow_run_id
        self.refresh = set(spec.refresh)
        self.isolate = spec.runner == "local"
        self.status: dict[str, str] = {}
        self.failures: dict[str, str] = {}
        self.intervals: list[list[float]] = []
        self.log = get_run_logger()

    def submit(self, call: StageCall):
        if call.stage.name in self.refresh and call.out.exists():   # recompute from scratch
            shutil.rmtree(call.out)
        return submit_call(call, self.isolate)

    def finish(self, call: StageCall, fut, required: bool = False) -> dict | None:
        """The stage's manifest, or None when it failed (``required``: its failure ends the study)."""
        if required:
            manifest, how = fut.result()
        else:
            fut.wait()
            if not fut.state.is_completed():
                self.failures[call.label] = f"{call.stage.name} failed: {fut.state.message}"
                self.log.error(f"{call.label} failed; its cells will be marked missing ({fut.state.message})")
                return None
            manifest, how = fut.result()
        self.status[call.label] = how
        self.intervals.append(manifest.get("stage_interval", [0, 0]))
        return manifest

    def cached(self, call: StageCall) -> bool:
        return self.status[call.label] == CACHED

    def logged(self, label: str, folder, call):
        """A tracking call (a ``TrackingCall``, or any callable of none) that must not fail the study: the
        stage's result is on disk either way. A persistent failure (after the store's own retries) is recorded
        in the stage folder (``tracking_error.json``), replayed onto this study run by ``tgm report``
        (``tgm.track.sync``) or logged anew by the next ``tgm ablate``, which logs cached stages too."""
        from tgm.track.mlflow_store import redact_value

        try:
            out = call(self.tracker, self.parent) if isinstance(call, TrackingCall) else call()
        except Exception as e:  # noqa: BLE001
            msg = f"{type(e).__name__}: {redact_value(str(e))}"[:2000]
            self.log.error(f"{label}: could not log to MLflow ({msg}); recorded in {folder}/{sync.ERROR_FILE}")
            sync.record_failure(folder, label=label, error=msg, experiment=self.spec.experiment_name,
                                parent=self.parent, call=call if isinstance(call, TrackingCall) else None)
            self.failures[f"tracking/{label}"] = msg
            return None
        sync.clear(folder, label)
        return out


def start_study_run(spec: StudySpec, tracker: Tracker, flow_run_id: str | None, task_runner: str | None) -> str:
    """The study's parent run (runs of a study killed outright, kill -9, are marked FAILED first)."""
    from tgm.track.lineage import machine_description

    stale = tracker.fail_stale_runs()
    if stale:
        get_run_logger().warning(f"marked {len(stale)} run(s) of a killed study FAILED: {stale}")
    return tracker.start_parent(study_run_name(spec.preset), params=spec.logged_params(),
                                tags={"preset": spec.preset, "prefect_flow_run_id": flow_run_id,
                                      "runner": spec.runner, "task_runner": task_runner,
                                      "machine": machine_description(), **spec.sweep_tags()})


def run_demos_and_replays(run: StudyRun) -> dict[str, StageCall]:
    """Demos, then each distinct replay; {variant: its replay's call}."""
    spec, fid = run.spec, run.flow_run_id
    demos = plan.demos_call(spec.configs, spec.preset, spec.work)
    dm = run.finish(demos, run.submit(demos), required=True)
    run.logged("demos", demos.out, TrackingCall(call="log_demos", kwargs={
        "manifest": dm, "content_key": demos.key, "flow_run_id": fid, "cached": run.cached(demos)}))
    replay_of = plan.replay_calls(spec.configs, demos.out, spec.work)
    distinct = {c.key: c for c in replay_of.values()}
    futs = {k: run.submit(c) for k, c in distinct.items()}
    for k, c in distinct.items():
        rm = run.finish(c, futs[k], required=True)
        run.logged(c.label, c.out, TrackingCall(call="log_replay", kwargs={
            "manifest": rm, "content_key": c.key, "demos_hash": dm["content_hash"], "flow_run_id": fid,
            "cached": run.cached(c), "name": c.label.removeprefix("replay/"), "variant": c.variant}))
    return replay_of


def run_trainings_and_evaluations(run: StudyRun, replays: dict[str, StageCall]) -> dict[str, float]:
    """Every variant on every training seed, each trained policy evaluated as it finishes; the mean headline
    success of each variant over its training seeds."""
    spec, fid, cfgs = run.spec, run.flow_run_id, run.spec.configs
    trains = plan.train_calls(cfgs, spec.seeds, {v: c.out for v, c in replays.items()}, spec.work)
    train_futs = {vs: run.submit(c) for vs, c in trains.items()}
    workers = plan.eval_workers(len(trains))
    evals, train_split, train_runs = [], [], {}
    for (v, seed), call in trains.items():
        tm = run.finish(call, train_futs[v, seed])
        if tm is None:
            continue
        fresh = run.status[call.label] == RAN   # a cached policy is registered already: don't add versions
        train_runs[v, seed] = run.logged(call.label, call.out, TrackingCall(call="log_train", kwargs={
            "manifest": tm, "cfg_dict": call.cfg_json, "content_key": call.key, "replay_key": replays[v].key,
            "flow_run_id": fid, "cached": not fresh,
            "register": fresh and seed == spec.seeds[0], "train_seed": seed}))
        for suite in plan.suites_in_order(cfgs[v]):
            e = plan.eval_call(call, suite, workers, spec.work)
            evals.append((e, run.submit(e)))
        dark = plan.train_split_tasks(v, cfgs[v].demos.tasks)
        if dark:   # Table III also reports success on the training seeds
            train_split.append((call, dark))
    for call, dark in train_split:   # the short training-seed evaluations go last, so the pool's final tasks are short
        e = plan.eval_call(call, "rlbench", workers, spec.work, split="train", tasks=dark)
        evals.append((e, run.submit(e)))
    per_seed: dict[str, list[float]] = {}
    for e, fut in evals:
        if run.finish(e, fut) is None:
            continue
        split, suite = e.options["split"], e.options["suite"]
        res = run.logged(e.label, e.out, TrackingCall(call="log_evaluate", kwargs={
            "eval_dir": str(e.out), "variant": e.variant, "suite": suite, "content_key": e.key,
            "train_run": train_runs.get((e.variant, e.seed)), "flow_run_id": fid, "split": split,
            "cached": run.cached(e), "train_seed": e.seed}))
        if res is None:   # not logged: the failure is recorded in the stage folder, the stage's result kept
            continue
        if is_headline(suite, split) and res["success_avg"] is not None:   # log_evaluate put it on the train run
            per_seed.setdefault(e.variant, []).append(res["success_avg"])
    return {v: sum(xs) / len(xs) for v, xs in per_seed.items()}


def choose_champion(tracker: Tracker, success: dict[str, float]) -> None:
    """The registry's champion alias: the ``full`` variant's policy, when it was evaluated."""
    if "full" in success:
        try:
            tracker.set_champion(variant="full")
        except LookupError:
            pass


def run_report(run: StudyRun) -> dict:
    """The study's report, compiled from MLflow, logged as the study run's artifacts and Prefect's artifact."""
    spec = run.spec
    report_dir = spec.work / "reports" / spec.experiment_name
    t_report = time.time()
    written = run.logged("report", report_dir, lambda: report_task(spec.experiment_name, str(report_dir),
                                                                   run.tracker.uri, run.parent)) or {}
    run.intervals.append([t_report, time.time()])
    run.logged("report/artifacts", report_dir, TrackingCall(call="log_report", kwargs={"report_dir": str(report_dir)}))
    md = report_dir / "report.md"
    if md.exists():
        create_markdown_artifact(md.read_text()[:200_000], key=f"tgm-report-{spec.preset}".replace("_", "-"),
                                 description=f"TGM-VLA ablation ({spec.preset})")
    return {"report_dir": str(report_dir), "files": {k: str(p) for k, p in written.items()}}


def union_seconds(intervals, since: float) -> float:
    """Seconds of wall clock (after ``since``) during which at least one stage was running."""
    spans = sorted((max(a, since), b) for a, b in intervals if b > since)
    total, end = 0.0, since
    for a, b in spans:
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def finish_study(run: StudyRun, success: dict[str, float], wall: float, since: float) -> dict:
    """The study run's metrics (wall time, the share of it no stage ran, each variant's success), its failures,
    and its end: FAILED when every policy's result was lost."""
    stage_s = union_seconds(run.intervals, since)
    overhead = {"stage_time_s": stage_s, "orchestration_share": max(0.0, 1 - stage_s / wall) if wall else 0.0}
    run.tracker.log_metrics(run.parent, {"wall_time_s": wall, **overhead,
                                         **{study_success_metric(v): s for v, s in success.items() if s is not None}})
    failures = run.failures
    run.tracker.set_tags(run.parent, {"failures": "; ".join(f"{k}: {m}" for k, m in failures.items())[:4000]
                                      or "none"})
    lost = [k for k in failures if not k.startswith("tracking/")]   # a tracking failure loses no result
    n_policies = len(run.spec.configs) * len(run.spec.seeds)
    run.tracker.end(run.parent, "FAILED" if lost and len(lost) >= n_policies else "FINISHED")
    return overhead


def run_study(spec: StudySpec, flow_run_id: str | None, task_runner: str | None) -> dict:
    """The whole study on the current flow's task runner; the result ``tgm ablate`` prints."""
    from tgm.track.mlflow_store import redact_value

    t0, t_wall0 = time.perf_counter(), time.time()
    tracker = Tracker(spec.uri(), spec.experiment_name)
    parent = start_study_run(spec, tracker, flow_run_id, task_runner)
    run = StudyRun(spec, tracker, parent, flow_run_id)
    with tracker.system_metrics(parent, interval_s=15.0):   # CPU, memory of the whole study
        success = run_trainings_and_evaluations(run, run_demos_and_replays(run))
        choose_champion(tracker, success)
        report = run_report(run)
        wall = time.perf_counter() - t0
        overhead = finish_study(run, success, wall, t_wall0)
        print(f"ablation {spec.preset}: {len(spec.configs)} variants, success {success}, report in "
              f"{report['report_dir']} ({wall:.0f} s)")
        return {"parent_run_id": parent, "experiment": spec.experiment_name, "success": success,
                "failures": run.failures, "stages": run.status, **overhead, **report, "wall_time_s": wall,
                "tracking_uri": redact_value(tracker.uri)}
