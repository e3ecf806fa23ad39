"""The one Prefect task that runs a stage: Prefect adds retries and fan-out; whether a stage is finished is read
from its output folder's manifest alone (``Stage.finished``), so Prefect's own cache is off."""

from __future__ import annotations

from pathlib import Path

from prefect import task
from prefect.cache_policies import NO_CACHE

from tgm.core.stage import CACHED, RAN, Stage
from tgm_flows.common import dask_resources, run_isolated, stage_gpus, stage_timeout_s

__all__ = ["CACHED", "RAN", "report_task", "scaling_task", "stage_task", "submit_call", "submit_stage"]


# No Prefect timeout_seconds: in a worker thread it cannot interrupt the blocked wait and only logs a warning per
# task; the stage's own limit (run_isolated kills the stage process and its children) is what ends a hung stage
@task(cache_policy=NO_CACHE, retries=1, retry_delay_seconds=2)
def stage_task(stage: Stage, cfg_json: dict, inputs: dict[str, str], out_dir: str, key: str,
               isolate: bool = True, **options) -> tuple[dict, str]:
    """(manifest, "cached" | "ran"): the finished output of ``stage`` for ``key`` in ``out_dir``, made if missing.
    ``isolate``: run the stage in its own process (a simulator crash cannot take the flow down). The stage folder
    has one writer at a time (``owned``): another process making the same folder is waited for, then reused."""
    from tgm.config import validate_config

    def make() -> dict:
        return run_isolated(stage.run, validate_config(cfg_json), inputs, out_dir, key, isolate=isolate,
                            timeout_s=stage_timeout_s(), gpus=stage_gpus(stage.name, cfg_json), **options)

    return stage.obtain(out_dir, key, make, wait_s=stage_timeout_s())


def submit_stage(stage: Stage, cfg_json: dict, inputs: dict[str, str | Path], out_dir: str | Path, key: str,
                 isolate: bool = True, **options):
    """Submit ``stage_task`` under the stage's name (the Prefect UI shows demos / replay / train / evaluate), with
    the GPUs it declares as Dask worker resources."""
    with dask_resources(stage_gpus(stage.name, cfg_json)):
        return stage_task.with_options(name=stage.name, task_run_name=f"{stage.name}-{key[:8]}").submit(
            stage, cfg_json, {n: str(p) for n, p in inputs.items()}, str(out_dir), key, isolate, **options)


def submit_call(call, isolate: bool = True):
    """Submit a planned stage call (``tgm_flows.plan.StageCall``)."""
    return submit_stage(call.stage, call.cfg_json, call.inputs, call.out, call.key, isolate, **call.options)


@task(name="report", cache_policy=NO_CACHE, retries=0)
def report_task(experiment: str, out_dir: str, tracking_uri: str | None, parent_run_id: str) -> dict:
    from tgm_reports.compile import compile_report

    return compile_report(experiment, out_dir, tracking_uri=tracking_uri, parent_run_id=parent_run_id)


@task(name="scaling-report", cache_policy=NO_CACHE, retries=0)
def scaling_task(experiment: str, key: str, out_dir: str, tracking_uri: str | None) -> dict:
    from tgm_reports.scaling import compile_scaling

    return compile_scaling(experiment, key, out_dir, tracking_uri)
