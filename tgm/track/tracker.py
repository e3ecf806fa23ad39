"""The tracker: explicit-run-id MLflow access for one study (experiment); the conventions are in
``tgm.track.mlflow_store``."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from tgm.track.contract import PARENT_STAGE, PARENT_TAG, STAGES
from tgm.track.lineage import _prefect_flow_run_id, environment_params, git_tags, hardware_description
from tgm.track.registry import Registry
from tgm.track.secrets import redact_tree
from tgm.track.sanitise import BATCH_METRICS, BATCH_PARAMS, BATCH_TAGS, DATASET_DIGEST_MAX, clean_params, clean_tags
from tgm.track.store import TrackingError, _retry, artifact_root_for, check_server, check_uri, default_tracking_uri
from tgm.track.store import resolve_tracking_uri, sqlite_path

DEFAULT_EXPERIMENT = "tgm"
OWNER_HOST_TAG, OWNER_PID_TAG = "tgm.host", "tgm.pid"   # the process that writes a run
# MLflow 3's UI opens experiments without this tag on its GenAI "Overview" page (traces), not the runs table
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND = "custom_model_development"


class Tracker(Registry):
    """Explicit-run-id MLflow access for one study (experiment).

    >>> t = Tracker()                                     # project SQLite store, experiment "tgm"
    >>> parent = t.start_parent("ablation-quick", params=cfg_dict, tags={"preset": "quick"})
    >>> rid = t.start_child(parent, "train", "train/full", tags={"variant": "full"})
    >>> t.log_metric_series(rid, "loss", [(0, 1.2), (10, 0.8)]); t.end(rid)
    """

    def __init__(self, uri: str | None = None, experiment: str = DEFAULT_EXPERIMENT, create: bool = True):
        from mlflow import MlflowClient

        from tgm.config import ConfigError, check_name
        from tgm.core.lock import exclusive

        self.uri = resolve_tracking_uri(uri)
        try:
            check_name(experiment, "experiment")
        except ConfigError as e:
            raise TrackingError(str(e)) from None
        check_uri(self.uri, default=self.uri == default_tracking_uri())
        check_server(self.uri)
        db = sqlite_path(self.uri)
        init_lock = contextlib.nullcontext()
        if db is not None:
            if create:
                db.parent.mkdir(parents=True, exist_ok=True)
            elif not db.exists():
                raise LookupError(f"no MLflow store at {db}")
            # MLflow creates and migrates the schema on first use; two fresh processes would race its migrations
            # ("duplicate column name"): the first to come does it under this lock, the other then finds it done
            init_lock = exclusive(db.with_name(db.name + ".init.lock"), f"the schema of {db}", wait_s=300)
        self.experiment_name = experiment
        with init_lock:   # MlflowClient() itself opens the store, creating and migrating its schema
            self.client = _retry(MlflowClient, tracking_uri=self.uri, registry_uri=self.uri)
            if create:
                self.experiment_id = self.ensure_experiment(experiment)
            else:
                exp = _retry(self.client.get_experiment_by_name, experiment)
                if exp is None:
                    raise LookupError(f"no MLflow experiment {experiment!r} in {self.uri}")
                self.experiment_id = exp.experiment_id

    # -- experiments
    def ensure_experiment(self, name: str) -> str:
        exp = _retry(self.client.get_experiment_by_name, name)
        if exp is not None:
            if exp.lifecycle_stage == "deleted":
                _retry(self.client.restore_experiment, exp.experiment_id)
            if EXPERIMENT_KIND_TAG not in exp.tags:
                _retry(self.client.set_experiment_tag, exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND)
            return exp.experiment_id
        root = artifact_root_for(self.uri)
        location = f"{root}/{name}" if root else None
        try:
            return _retry(self.client.create_experiment, name, artifact_location=location,
                          tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND})
        except Exception:
            exp = _retry(self.client.get_experiment_by_name, name)   # another process won the race
            if exp is None:
                raise
            return exp.experiment_id

    # -- runs
    def _create(self, name: str, tags: dict[str, str], start_time: float | None = None) -> str:
        """A new run; ``start_time`` (seconds since the epoch): when what it records began (default: now)."""
        import socket

        # which process writes the run: a later study marks the runs of a dead writer FAILED (fail_stale_runs)
        owner = {OWNER_HOST_TAG: socket.gethostname(), OWNER_PID_TAG: str(os.getpid())}
        run = _retry(self.client.create_run, self.experiment_id, run_name=name, tags={**tags, **owner},
                     start_time=None if start_time is None else int(start_time * 1000), idempotent=False)
        return run.info.run_id

    def fail_stale_runs(self) -> list[str]:
        """Mark FAILED every RUNNING run of this experiment whose writer process (on this host) is gone: a study
        killed with ``kill -9`` or a power cut leaves its runs RUNNING. Returns their ids."""
        import socket

        import psutil

        host, stale = socket.gethostname(), []
        for run in self.find_runs(filter=f"attributes.status = 'RUNNING' and tags.`{OWNER_HOST_TAG}` = '{host}'"):
            pid = run.data.tags.get(OWNER_PID_TAG, "")
            alive = pid.isdigit() and psutil.pid_exists(int(pid)) and int(pid) != os.getpid()
            if pid.isdigit() and not alive:
                self.set_tags(run.info.run_id, {"tgm.ended_by": "a later run: its writer process was gone"})
                self.end(run.info.run_id, "FAILED")
                stale.append(run.info.run_id)
        return stale

    def end_open_runs(self, status: str = "KILLED") -> list[str]:
        """End every RUNNING run this process created in this experiment (a study stopped by a signal)."""
        import socket

        ended = []
        for run in self.find_runs(filter=f"attributes.status = 'RUNNING' and tags.`{OWNER_HOST_TAG}` = "
                                         f"'{socket.gethostname()}' and tags.`{OWNER_PID_TAG}` = '{os.getpid()}'"):
            self.end(run.info.run_id, status)
            ended.append(run.info.run_id)
        return ended

    def start_parent(self, name: str, params: Mapping[str, Any] | None = None,
                     tags: Mapping[str, Any] | None = None) -> str:
        base = {"stage": PARENT_STAGE, **git_tags()}
        rid = self._create(name, clean_tags({**base, **(tags or {})}))
        if params:
            self.log_params(rid, params)
        return rid

    def start_child(self, parent_id: str, stage: str, name: str | None = None,
                    params: Mapping[str, Any] | None = None, tags: Mapping[str, Any] | None = None,
                    start_time: float | None = None) -> str:
        if stage not in STAGES:
            raise ValueError(f"unknown stage {stage!r}; valid stages: {list(STAGES)}")
        base = {PARENT_TAG: parent_id, "stage": stage, **git_tags()}
        rid = self._create(name or stage, clean_tags({**base, **(tags or {})}), start_time=start_time)
        if params:
            self.log_params(rid, params)
        return rid

    @contextlib.contextmanager
    def child(self, parent_id: str, stage: str, name: str | None = None, params=None, tags=None,
              interval: Sequence[float] | None = None):
        """``with tracker.child(parent, "train", "train/full") as rid:`` ends FINISHED, or FAILED on error.
        ``interval`` ([start, end], seconds since the epoch): the stage's own, which the run's start and end
        then show (the run is logged after the stage), also on failure."""
        start, end = (interval or (None, None))[:2]
        rid = self.start_child(parent_id, stage, name, params=params, tags=tags, start_time=start)
        try:
            yield rid
        except BaseException:
            self.end(rid, "FAILED", end_time=end)
            raise
        self.end(rid, "FINISHED", end_time=end)

    def end(self, run_id: str, status: str = "FINISHED", end_time: float | None = None) -> None:
        """``end_time`` (seconds since the epoch): when what the run records ended (default: now)."""
        _retry(self.client.set_terminated, run_id, status,
               end_time=None if end_time is None else int(end_time * 1000))

    # -- logging
    def log_params(self, run_id: str, params: Mapping[str, Any]) -> None:
        from mlflow.entities import Param

        items = sorted(clean_params(params).items())
        for i in range(0, len(items), BATCH_PARAMS):
            _retry(self.client.log_batch, run_id,
                   params=[Param(k, v) for k, v in items[i:i + BATCH_PARAMS]], synchronous=True)

    def log_config(self, run_id: str, cfg: Mapping[str, Any] | Any) -> None:
        """The config as dotted params and as ``config.json`` (secrets redacted in both)."""
        if hasattr(cfg, "model_dump"):
            cfg = cfg.model_dump(mode="json")
        self.log_params(run_id, cfg)
        self.log_dict(run_id, redact_tree(cfg), "config.json")

    def log_metrics(self, run_id: str, metrics: Mapping[str, float], step: int | None = None) -> None:
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        ms = [Metric(str(k), float(v), ts, int(step or 0)) for k, v in metrics.items() if v is not None]
        for i in range(0, len(ms), BATCH_METRICS):
            _retry(self.client.log_batch, run_id, metrics=ms[i:i + BATCH_METRICS], synchronous=True)

    def log_metric_series(self, run_id: str, name: str, points: Iterable[tuple[int, float]]) -> None:
        """A whole curve ``[(step, value), ...]`` in a few ``log_batch`` calls."""
        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        ms = [Metric(name, float(v), ts, int(s)) for s, v in points]
        for i in range(0, len(ms), BATCH_METRICS):
            _retry(self.client.log_batch, run_id, metrics=ms[i:i + BATCH_METRICS], synchronous=True)

    def set_tags(self, run_id: str, tags: Mapping[str, Any]) -> None:
        from mlflow.entities import RunTag

        items = sorted(clean_tags(tags).items())
        for i in range(0, len(items), BATCH_TAGS):
            _retry(self.client.log_batch, run_id,
                   tags=[RunTag(k, v) for k, v in items[i:i + BATCH_TAGS]], synchronous=True)

    def set_lineage(self, run_id: str, *, input_hashes: Mapping[str, str] | None = None,
                    flow_run_id: str | None = None, variant: str | None = None, stage: str | None = None) -> None:
        """The standard lineage tags: ``mlflow.source.git.commit``, ``input_hash/<name>``, ``prefect_flow_run_id``
        (taken from ``prefect.runtime`` when not given and Prefect is running), ``variant``, ``stage``."""
        tags: dict[str, Any] = {**git_tags(),
                                "prefect_flow_run_id": flow_run_id or _prefect_flow_run_id(),
                                "variant": variant, "stage": stage}
        for k, v in (input_hashes or {}).items():
            tags[f"input_hash/{k}"] = v
        self.set_tags(run_id, tags)

    def log_dataset(self, run_id: str, name: str, content_hash: str, source: str | Path | None = None,
                    context: str = "input", profile: Mapping[str, Any] | None = None) -> None:
        """A stage folder the run consumed (or produced: ``context="output"``) as an MLflow dataset: ``name``
        (demos, replay/<strategy>), digest = the first 36 characters of its ``content_hash`` (the full hash is
        the dataset's ``content_hash`` tag and in its profile), source = the folder."""
        from mlflow.entities import Dataset, DatasetInput, InputTag

        if not content_hash:
            return
        src = json.dumps({"uri": Path(source).resolve().as_uri() if source else None,
                          "content_hash": content_hash})
        ds = Dataset(name=name, digest=str(content_hash)[:DATASET_DIGEST_MAX], source_type="local", source=src,
                     profile=json.dumps({"content_hash": content_hash, **(profile or {})}, default=str))
        tags = [InputTag("mlflow.data.context", context), InputTag("content_hash", str(content_hash))]
        _retry(self.client.log_inputs, run_id, datasets=[DatasetInput(ds, tags=tags)])

    def log_environment(self, run_id: str, hardware: bool = True) -> None:
        """``env.*`` params (Python, platform, TGM_/MLFLOW_/PREFECT_/... variables, secrets redacted) and, for
        train runs, the ``hardware`` tag the reports show."""
        self.log_params(run_id, environment_params())
        if hardware:
            self.set_tags(run_id, {"hardware": hardware_description()})

    def log_artifact(self, run_id: str, path: str | Path, artifact_path: str | None = None) -> None:
        p = Path(path)
        if p.is_dir():
            _retry(self.client.log_artifacts, run_id, str(p), artifact_path)
        else:
            _retry(self.client.log_artifact, run_id, str(p), artifact_path)

    def log_dict(self, run_id: str, obj: Any, artifact_file: str) -> None:
        with tempfile.TemporaryDirectory() as d:
            f = Path(d) / Path(artifact_file).name
            f.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str))
            parent = str(Path(artifact_file).parent)
            self.log_artifact(run_id, f, None if parent == "." else parent)

    # -- system metrics
    @contextlib.contextmanager
    def system_metrics(self, run_id: str, interval_s: float = 10.0):
        """System metrics on an explicit run: MLflow's ``SystemMetricsMonitor`` (it takes a run id and a
        tracking URI, unlike the fluent ``enable_system_metrics_logging``) plus this process's CPU % and RSS
        (``system/process_cpu_percent``, ``system/process_rss_mb``) sampled by psutil at start and end."""
        monitor = None
        try:
            from mlflow.system_metrics.system_metrics_monitor import (
                SystemMetricsMonitor,
            )

            monitor = SystemMetricsMonitor(run_id, sampling_interval=interval_s, tracking_uri=self.uri)
            monitor.start()
        except Exception:  # noqa: BLE001 - system metrics are best effort
            monitor = None
        self._log_process_metrics(run_id, step=0)
        try:
            yield
        finally:
            self._log_process_metrics(run_id, step=1)
            if monitor is not None:
                with contextlib.suppress(Exception):
                    monitor.finish()

    def _log_process_metrics(self, run_id: str, step: int) -> None:
        try:
            import psutil

            proc = psutil.Process()
            cpu = proc.cpu_percent(interval=0.1)
            rss = proc.memory_info().rss / 2 ** 20
            self.log_metrics(run_id, {"system/process_cpu_percent": cpu, "system/process_rss_mb": rss,
                                      "system/cpu_utilization_percentage_host": psutil.cpu_percent(None)},
                             step=step)
        except Exception:  # noqa: BLE001
            pass

    # -- queries
    def find_runs(self, experiment: str | None = None, filter: str = "", parent_id: str | None = None,
                  order_by: list[str] | None = None) -> list:
        """All runs of ``experiment`` (default: this tracker's) matching an MLflow filter string, paginated.
        ``parent_id`` restricts to direct children."""
        exp_id = self.experiment_id
        if experiment and experiment != self.experiment_name:
            exp = _retry(self.client.get_experiment_by_name, experiment)
            if exp is None:
                return []
            exp_id = exp.experiment_id
        if parent_id:
            clause = f"tags.mlflow.parentRunId = '{parent_id}'"
            filter = f"{filter} and {clause}" if filter else clause
        runs, token = [], None
        while True:
            page = _retry(self.client.search_runs, [exp_id], filter_string=filter, max_results=1000,
                          order_by=order_by or ["attributes.start_time DESC"], page_token=token)
            runs.extend(page)
            token = page.token
            if not token:
                return runs

    def latest_parent(self, experiment: str | None = None, finished: bool = True):
        """The newest study run (``finished``: the newest that ended FINISHED, not one that crashed or runs)."""
        status = " and attributes.status = 'FINISHED'" if finished else ""
        runs = self.find_runs(experiment, filter=f"tags.stage = '{PARENT_STAGE}'{status}")
        return runs[0] if runs else None
