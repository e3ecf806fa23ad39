"""The ablation flow: the whole DAG of the study (``tgm_flows.study``), and the report flow.

    demos ──► replay[conventional | optimized] ──► train[variant] ──► evaluate[variant x suite] ──► report

A sweep (``StudySpec.sweep``) runs that study once per value, then the scaling report over its points.
Its one parameter is a ``StudySpec`` (``tgm_flows.spec``): ``tgm ablate`` builds it, the deployment
(prefect.yaml) passes it as a mapping; it is validated once, before any work.
"""

from __future__ import annotations

from prefect import flow
from prefect.runtime import flow_run

from tgm.core.io import state_dir
from tgm_flows.common import make_task_runner
from tgm_flows.spec import AblationParameterError, StudySpec, check_experiment, parse_sweep
from tgm_flows.tasks import report_task, scaling_task

__all__ = ["AblationParameterError", "StudySpec", "ablation", "report", "run_ablation", "study"]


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
def ablation(spec: StudySpec | None = None) -> dict:
    """Run (or resume) the study ``spec``. A Prefect flow's task runner is fixed when it starts, so this flow, the
    deployments' entrypoint and the CLI's alike, builds it from ``spec.runner`` and runs the stages in the
    ``study`` subflow on it: a deployment run honours every field the CLI path does.

    One study at a time writes a work folder and a SQLite store: a second is refused, naming the first. A study
    stopped by Ctrl-C, SIGTERM or an error ends its MLflow runs KILLED or FAILED; one killed outright (kill -9)
    leaves them RUNNING until the next study on the store marks them FAILED."""
    from tgm.core.lock import exclusive
    from tgm.track.store import store_lock, use_http_defaults

    spec = StudySpec.of(spec)   # a deployment's mapping, or a spec (validated once, its configs kept); None: quick
    task_runner = make_task_runner(spec.runner, max_workers=len(spec.configs) * len(spec.seeds))
    uri = spec.uri()
    use_http_defaults(uri)
    with exclusive(spec.work / ".lock", f"the work folder {spec.work}"), store_lock(uri):
        try:   # the subflow's parameters keep the ${env:NAME} references, never the secrets
            if spec.points:
                return _sweep(spec, study.with_options(task_runner=task_runner))
            return study.with_options(task_runner=task_runner)(spec=spec, flow_run_id=_flow_run_id())
        except BaseException as e:
            _end_open_runs(uri, spec.experiment_name, e)
            raise


@flow(name="study", log_prints=True)
def study(spec: StudySpec, flow_run_id: str | None = None) -> dict:
    """The stages of ``ablation`` on the task runner it was given (``ablation`` holds the locks);
    ``flow_run_id``: the ``ablation`` flow run the MLflow runs are tagged with."""
    from tgm_flows.study import run_study

    spec = StudySpec.of(spec)
    try:   # here, inside the subflow's task runner: its shutdown would wait for running stages before ablation sees
        return run_study(spec, flow_run_id or _flow_run_id(), _task_runner_name())
    except BaseException as e:
        _end_open_runs(spec.uri(), spec.experiment_name, e)
        raise


def _sweep(spec: StudySpec, run_point) -> dict:
    """Each point's study in the order given (a rerun reuses every finished stage), then the scaling report in
    ``<work>/reports/<experiment>/scaling/``."""
    results = {p.sweep_value: run_point(spec=p.hidden(), flow_run_id=_flow_run_id()) for p in spec.points}
    out = spec.work / "reports" / spec.experiment_name / "scaling"
    written = scaling_task(spec.experiment_name, parse_sweep(spec.sweep)[0], str(out), spec.uri())
    return {"sweep": spec.sweep, "experiment": spec.experiment_name, "points": results,
            "failures": {f"{v}/{k}": m for v, r in results.items() for k, m in r["failures"].items()},
            "scaling_dir": str(out), "scaling_files": {k: str(p) for k, p in written.items()}}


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


def run_ablation(spec: StudySpec) -> dict:
    """Run the flow on ``spec`` (the CLI's ``tgm ablate``). Everything that can be refused is refused before
    Prefect's server starts: the spec (validated when built), a busy work folder or store, a tracking server that
    does not answer. Credentials (URI userinfo, secret-looking ``--set`` values) reach the flow's parameters only
    as ``${env:NAME}`` references (``tgm.track.secrets``), never in plain text."""
    from tgm.core.lock import exclusive
    from tgm.track.mlflow_store import check_server, check_uri, default_tracking_uri, store_lock

    make_task_runner(spec.runner, max_workers=len(spec.configs) * len(spec.seeds))   # a bad runner fails here
    uri = spec.uri()
    check_uri(uri, default=uri == default_tracking_uri())
    check_server(uri)
    with exclusive(spec.work / ".lock", f"the work folder {spec.work}"), store_lock(uri):
        return ablation(spec=spec.hidden())


@flow(name="report", log_prints=True)
def report(experiment: str = "tgm-quick", out_dir: str | None = None, tracking_uri: str | None = None,
           parent_run_id: str | None = None) -> dict:
    """Regenerate every table and plot of a study from the tracking store alone (by default its newest finished
    study)."""
    from tgm.track.secrets import reveal
    from tgm.track.store import use_http_defaults

    experiment = check_experiment(experiment, "")
    tracking_uri = reveal(tracking_uri)
    use_http_defaults(tracking_uri)
    out = out_dir or str(state_dir() / "work" / "reports" / experiment)
    written = report_task(experiment, out, tracking_uri, parent_run_id)
    return {k: str(v) for k, v in written.items()}
