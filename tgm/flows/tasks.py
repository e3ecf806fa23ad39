"""Prefect tasks wrapping the stages. Each is cached by its content key (Prefect's cache, persisted as JSON)
and, independently of Prefect, skips work whose output folder already holds a complete manifest; simulator
crashes are retried."""

from __future__ import annotations

import time
from pathlib import Path

from prefect import task
from prefect.cache_policies import NO_CACHE

from tgm.flows.common import run_isolated


def _key_fn(context, parameters) -> str:
    return f"{context.task.name}-{parameters['key']}"


def _done(out_dir: Path, key: str) -> dict | None:
    from tgm.core.io import read_manifest

    m = read_manifest(out_dir)
    if m and m.get("flow_key") == key and m.get("complete", True):
        return m
    return None


def _stamp(out_dir: Path, manifest: dict, key: str, started: float) -> dict:
    """Mark the folder as finished for ``key``, with the wall-clock interval the stage ran in."""
    import time

    from tgm.core.io import write_manifest

    manifest = {**manifest, "flow_key": key, "stage_interval": [started, time.time()]}
    write_manifest(out_dir, manifest)
    return manifest


STAGE_TASK = dict(cache_key_fn=_key_fn, persist_result=True, result_serializer="json", retries=1,
                  retry_delay_seconds=2)


@task(name="demos", **STAGE_TASK)
def demos_task(key: str, cfg_json: dict, out_dir: str, isolate: bool = True) -> dict:
    out = Path(out_dir)
    if (m := _done(out, key)) is not None:
        return m
    started = time.time()
    d, sim = cfg_json["demos"], cfg_json["sim"]
    m = run_isolated("tgm.data.demos:generate_demos", d["tasks"], d["episodes_per_task"], out_dir, seed=d["seed"],
                     workers=d["workers"], image_size=sim["image_size"], progress=True, isolate=isolate,
                     balance_variations=d["balance_variations"])
    if m["incomplete"]:
        raise RuntimeError(f"demos incomplete (expert failures): {m['incomplete']}")
    return _stamp(out, m, key, started)


@task(name="replay", **STAGE_TASK)
def replay_task(key: str, replay_cfg_json: dict, demos_dir: str, out_dir: str, isolate: bool = True) -> dict:
    from tgm.config import ReplayConfig

    out = Path(out_dir)
    if (m := _done(out, key)) is not None:
        return m
    started = time.time()
    cfg = ReplayConfig.model_validate(replay_cfg_json)
    m = run_isolated("tgm.data.replay.build:build_replay", demos_dir, cfg, out_dir, isolate=isolate)
    return _stamp(out, m, key, started)


@task(name="train", **STAGE_TASK)
def train_task(key: str, cfg_json: dict, replay_dir: str, out_dir: str, isolate: bool = True,
               text_cache: str | None = None) -> dict:
    """``text_cache``: an instruction-feature cache shared by the study's variants (the frozen text encoder gives
    every variant the same features)."""
    from tgm.config import validate_config

    out = Path(out_dir)
    if (m := _done(out, key)) is not None:
        return m
    started = time.time()
    cfg = validate_config(cfg_json)
    m = run_isolated("tgm.train.loop:train_policy", cfg, replay_dir, out_dir, progress=True, isolate=isolate,
                     text_cache=text_cache)
    return _stamp(out, m, key, started)


@task(name="evaluate", **STAGE_TASK)
def evaluate_task(key: str, cfg_json: dict, policy_dir: str, suite: str, out_dir: str, workers: int,
                  isolate: bool = True, split: str = "test", tasks: list[str] | None = None) -> dict:
    from tgm.config import validate_config

    out = Path(out_dir)
    if (m := _done(out, key)) is not None:
        return m
    started = time.time()
    cfg = validate_config(cfg_json)
    m = run_isolated("tgm.evaluate.suites:evaluate_from_config", policy_dir, cfg, suite, out_dir, tasks=tasks,
                     workers=workers, progress=True, split=split, train_first_seed=cfg.demos.seed, isolate=isolate)
    from tgm.core.io import read_manifest

    return _stamp(out, {**(read_manifest(out) or {}), "summary": m, "complete": True}, key, started)


@task(name="report", cache_policy=NO_CACHE, retries=0)
def report_task(experiment: str, out_dir: str, tracking_uri: str | None, parent_run_id: str) -> dict:
    from tgm.reports.compile import compile_report

    return compile_report(experiment, out_dir, tracking_uri=tracking_uri, parent_run_id=parent_run_id)
