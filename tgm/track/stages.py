"""Stage manifests -> MLflow child runs, named as ``tgm.track.contract`` says.

The flows call these after each stage (fresh or cached), so every ablation flow run's parent run holds a
complete set of child runs and the tables compile from MLflow alone.
"""

from __future__ import annotations

import json
from pathlib import Path

from tgm.core.io import read_manifest
from tgm.data.cleaning import CLEANING_COUNTS
from tgm.track import contract as c
from tgm.track.mlflow_store import Tracker

HARDWARE_CPU = "1xCPU core"


REUSED_NOTE = ("Reused: this stage's output was made by an earlier study run and found finished (its content key "
               "matched); the run's start and end are that stage's own.")


def _common_tags(stage: str, key: str, flow_run_id: str | None, cached: bool, **extra) -> dict:
    note = {c.NOTE_TAG: REUSED_NOTE} if cached else {}   # the dashboard's description of the run
    return {"content_key": key, "prefect_flow_run_id": flow_run_id, "cached": str(bool(cached)).lower(),
            "stage": stage, **note, **extra}


def _interval(manifest: dict | None) -> list[float] | None:
    """The stage's own [start, end] (``tgm.core.stage.Stage.run``), which its run's start and end show."""
    iv = (manifest or {}).get("stage_interval")
    return list(iv) if iv and len(iv) == 2 and iv[0] and iv[1] else None


def log_demos(tr: Tracker, parent: str, manifest: dict, content_key: str, flow_run_id=None, cached=False) -> str:
    from tgm.sim.tasks import task_tags

    params = {k: manifest[k] for k in ("tasks", "episodes_per_task", "seed", "image_size")}
    kinds = {c.task_tags_tag(t): ",".join(task_tags(t)) for t in manifest["tasks"] if task_tags(t)}   # table groups
    with tr.child(parent, "demos", c.demos_run_name(), params=params,
                  tags=_common_tags("demos", content_key, flow_run_id, cached, **kinds),
                  interval=_interval(manifest)) as rid:
        tr.set_lineage(rid, input_hashes={"demos": manifest.get("content_hash", "")}, flow_run_id=flow_run_id,
                       stage="demos")
        tr.log_dataset(rid, "demos", manifest.get("content_hash", ""), context="output",
                       profile={"episodes": manifest.get("episodes", {})})
        tr.log_metrics(rid, {c.BYTES: manifest.get("bytes", 0), c.WALL_TIME: manifest.get("wall_time_s", 0.0),
                             **{c.episodes_metric(t): n for t, n in manifest.get("episodes", {}).items()},
                             **{c.failed_discarded_metric(t): n
                                for t, n in manifest.get("failed_discarded", {}).items()},
                             **{c.keyframe_agreement_metric(k): v
                                for k, v in manifest.get("heuristic_keyframe_agreement", {}).items()}})
        tr.log_dict(rid, manifest, c.MANIFEST_ARTIFACT)
    return rid


def log_replay(tr: Tracker, parent: str, manifest: dict, content_key: str, demos_hash: str, flow_run_id=None,
               cached=False, name: str | None = None, variant: str | None = None) -> str:
    """One run per replay: ``replay/<strategy>``, or ``replay/<name>`` tagged with the ``variant`` it was built
    for when a study has several replays of one strategy (the wo_<remedy> variants)."""
    strategy = manifest["strategy"]
    extra = {"variant": variant} if variant else {}
    with tr.child(parent, "replay", c.replay_run_name(name or strategy),
                  tags=_common_tags("replay", content_key, flow_run_id, cached, strategy=strategy, **extra),
                  interval=_interval(manifest)) as rid:
        tr.log_config(rid, manifest.get("config", {}))
        tr.set_lineage(rid, input_hashes={"demos": demos_hash}, flow_run_id=flow_run_id, stage="replay")
        tr.log_dataset(rid, "demos", demos_hash, context="training")
        tr.log_dataset(rid, c.replay_run_name(name or strategy), manifest.get("content_hash", ""), context="output",
                       profile={"samples": manifest.get("num_samples", 0)})
        kinds = manifest.get("counts_per_kind", {})
        metrics = {c.BYTES: manifest.get("bytes_on_disk", 0), c.SAMPLES: manifest.get("num_samples", 0),
                   "build_seconds": manifest.get("build_seconds", 0.0),
                   **{c.samples_metric(k): v for k, v in kinds.items()}}
        cleaning = manifest.get("cleaning", {})
        for remedy, rep in cleaning.get("remedies", {}).items():
            metrics[c.cleaning_metric(remedy)] = rep.get("num_changed", 0)
            for count in ("episodes_changed", "check_seconds", *CLEANING_COUNTS):
                if count in rep:
                    metrics[c.cleaning_metric(remedy, count)] = rep[count]
        if "checker_setup_seconds" in cleaning:
            metrics[c.CHECKER_SETUP_SECONDS] = cleaning["checker_setup_seconds"]
        tr.log_metrics(rid, metrics)
        hist = manifest.get("temporal_histogram", [])
        tr.log_dict(rid, {str(i): int(v) for i, v in enumerate(hist)}, c.HISTOGRAM_ARTIFACT)
        tr.log_dict(rid, manifest, c.MANIFEST_ARTIFACT)
    return rid


def log_train(tr: Tracker, parent: str, manifest: dict, cfg_dict: dict, content_key: str, replay_key: str,
              flow_run_id=None, cached=False, register: bool = True, train_seed: int = c.DEFAULT_TRAIN_SEED) -> str:
    """One train run per (variant, training seed): ``train/<variant>`` for seed 0, ``train/<variant>/seed<k>``
    otherwise, tagged ``train_seed``."""
    variant = manifest["variant"]
    with tr.child(parent, "train", c.train_run_name(variant, train_seed),
                  tags=_common_tags("train", content_key, flow_run_id, cached, variant=variant,
                                    **{c.TRAIN_SEED_TAG: str(int(train_seed))},
                                    strategy=manifest.get("replay_strategy"),
                                    hardware=HARDWARE_CPU if manifest.get("device") == "cpu"
                                    else manifest.get("device")), interval=_interval(manifest)) as rid:
        tr.log_config(rid, cfg_dict)
        tr.set_lineage(rid, input_hashes={"replay": replay_key}, flow_run_id=flow_run_id, variant=variant,
                       stage="train")
        tr.log_dataset(rid, c.replay_run_name(manifest.get("replay_strategy") or "replay"),
                       manifest.get("replay_content_hash") or replay_key, context="training")
        hist = manifest.get("history", [])
        for name in c.TRAIN_SERIES:
            pts = [(h["step"], h[name]) for h in hist if name in h]
            if pts:
                tr.log_metric_series(rid, name, pts)
        wall, steps = manifest.get("wall_time_s", 0.0), max(1, manifest.get("steps", 1))
        for h in manifest.get("success_curve", []):
            for task, rate in h["success"]["tasks"].items():
                tr.log_metrics(rid, {c.train_success_metric(task): 100.0 * rate,
                                     c.ELAPSED: wall * h["step"] / steps}, step=h["step"])
            for task, rate in h["success"].get("val", {}).get("tasks", {}).items():
                tr.log_metrics(rid, {c.val_success_metric(task): 100.0 * rate}, step=h["step"])
        diagnosis = manifest.get("diagnosis") or {}
        if diagnosis:   # Scenario A/B/C per task (Sec. III-A), with its evidence as an artifact
            tr.set_tags(rid, {c.diagnosis_tag(t): d["scenario"] for t, d in diagnosis.items()})
            tr.log_dict(rid, diagnosis, "diagnosis.json")
        tr.log_metrics(rid, {c.WALL_TIME: wall, "samples_per_s": manifest.get("samples_per_s", 0.0),
                             "parameters": manifest.get("parameters", 0)})
        tr.log_metrics(rid, manifest.get("action_errors") or {})   # translation (cm) / rotation (deg) errors
        tr.log_dict(rid, {k: v for k, v in manifest.items() if k != "history"}, c.MANIFEST_ARTIFACT)
        if register and manifest.get("policy") and Path(manifest["policy"]).is_dir():
            try:
                tr.register_policy(rid, manifest["policy"],
                                   tags={"variant": variant, c.TRAIN_SEED_TAG: str(int(train_seed))})
            except Exception as e:  # noqa: BLE001 - the registry is a convenience, never a reason to fail
                tr.set_tags(rid, {"model_registry_error": str(e)[:250]})
    return rid


def log_evaluate(tr: Tracker, parent: str, eval_dir: str | Path, variant: str, suite: str, content_key: str,
                 train_run: str | None = None, flow_run_id=None, cached=False, split: str = c.TEST_SPLIT,
                 train_seed: int = c.DEFAULT_TRAIN_SEED) -> dict:
    """One child run per (suite, setting) of the policy trained on ``train_seed``: success per task and repeat
    (percent, as ``success_by_repeat`` gives it), the per-episode outcomes (``outcomes.json``) and the full
    episode records (``episodes.json``) attached. The headline evaluation (``c.is_headline``) also logs its
    ``success_avg`` onto ``train_run``, so the variant's train run carries its success too."""
    from tgm.evaluate.stats import success_by_repeat

    eval_dir = Path(eval_dir)
    records = [json.loads(line) for line in (eval_dir / "episodes.jsonl").read_text().splitlines() if line.strip()]
    table = success_by_repeat(records, by=("task", "setting"))
    interval = _interval(read_manifest(eval_dir))
    runs, averages = {}, []
    for setting, sub in table.groupby("setting"):
        with tr.child(parent, "evaluate", c.evaluate_run_name(variant, suite, setting, split, train_seed),
                      tags=_common_tags("evaluate", content_key, flow_run_id, cached, variant=variant, suite=suite,
                                        setting=setting, split=split, train_run=train_run,
                                        **{c.TRAIN_SEED_TAG: str(int(train_seed))}), interval=interval) as rid:
            metrics = {}
            for _, row in sub.iterrows():
                metrics[c.success_metric(row["task"], int(row["repeat"]))] = float(row["success"])
            means = sub.groupby("task")["success"].mean()
            metrics[c.SUCCESS_AVG] = float(means.mean())
            averages.append(metrics[c.SUCCESS_AVG])
            tr.log_metrics(rid, metrics)
            srec = [r for r in records if (r.get("setting") or r.get("perturbation") or c.NO_PERTURBATION) == setting]
            tr.log_dict(rid, c.outcomes_payload(srec), c.OUTCOMES_ARTIFACT)
            tr.log_dict(rid, srec, c.EPISODES_ARTIFACT)
            runs[setting] = rid
    summary = eval_dir / "summary.json"
    if summary.exists() and runs:
        tr.log_artifact(next(iter(runs.values())), summary)
    success_avg = sum(averages) / len(averages) if averages else None
    if train_run and success_avg is not None and c.is_headline(suite, split):
        tr.log_metrics(train_run, {c.SUCCESS_AVG: success_avg})   # the runs table compares train runs by it
    return {"runs": runs, "success_avg": success_avg}


def log_report(tr: Tracker, parent: str, report_dir: str | Path) -> None:
    """The study's compiled report (tables, figures, ``report.md``) as the study run's ``report`` artifacts."""
    tr.log_artifact(parent, Path(report_dir), "report")
