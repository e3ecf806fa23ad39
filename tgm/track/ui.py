"""A light MLflow UI on the study's store: one worker, no job execution (about 5 s and 0.5 GB, instead of the
default server's 14 processes and 2.4 GB)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from tgm.track.contract import PARENT_TAG, SUCCESS_AVG, TRAIN_SEED_TAG
from tgm.track.mlflow_store import (
    DEFAULT_EXPERIMENT,
    _retry,
    artifact_root_for,
    resolve_tracking_uri,
)

# MLflow 3's saved runs-table views: an experiment tag per view (listed under "Views"), opened by the URL's
# ?viewStateShareKey=<key>; the only way a URL selects the table's columns (its metric columns are hidden by default)
VIEW_TAG_PREFIX = "mlflow.sharedViewState."
VIEW_PARAM = "viewStateShareKey"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _mlflow_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("mlflow")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("mlflow")
    return [found] if found else [sys.executable, "-m", "mlflow"]


def start_ui(uri: str | None = None, host: str = "127.0.0.1", port: int | None = 5000,
             experiment: str = DEFAULT_EXPERIMENT, parent_run_id: str | None = None, timeout_s: float = 90.0,
             log_file: str | Path | None = None):
    """Start ``mlflow ui`` on ``uri`` (default: the project's store), wait until it answers, and return
    ``(process, url)``; on a tracking server (``http(s)://``) start nothing and return ``(None, url on it)``.
    ``url`` is the experiment's runs table ``http://HOST:PORT/#/experiments/<id>/runs`` (MLflow 3.18 opens a bare
    ``#/experiments/<id>`` on its GenAI trace "Overview", and the runs table folds child runs under their parent);
    with ``parent_run_id`` (a run id, or ``"latest"`` for the latest study) it is that study's saved view
    (:func:`save_success_view`: one row per variant with its ``success_avg``), or, where the view cannot be
    saved, the study run's page ``#/experiments/<id>/runs/<parent>``, which lists every stage run by name.
    ``port=None`` or 0 picks a free port. Stop it with :func:`stop_ui`."""
    from tgm.track.mlflow_store import Tracker

    uri = resolve_tracking_uri(uri)
    tracker = Tracker(uri, experiment)                   # also creates the schema/experiment if new
    exp_id = tracker.experiment_id
    if parent_run_id == "latest":
        latest = tracker.latest_parent()
        parent_run_id = latest.info.run_id if latest else None
    view = None
    if parent_run_id:
        try:
            view = save_success_view(tracker, parent_run_id)
        except Exception:  # noqa: BLE001 - the view is a convenience: the study's page is the fallback
            view = None
    if is_server_uri(uri):                               # a tracking server has its own UI: no process to start
        return None, study_url(uri.rstrip("/"), exp_id, parent_run_id, view)
    port = port or free_port(host)
    cmd = _mlflow_cmd() + ["ui", "--workers", "1", "--host", host, "--port", str(port),
                           "--backend-store-uri", uri]
    root = artifact_root_for(uri)
    if root:
        cmd += ["--default-artifact-root", root]
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    out = open(log_file, "ab") if log_file else subprocess.DEVNULL
    proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    base = f"http://{host}:{port}"
    try:
        _wait_healthy(proc, base, timeout_s, cmd)
    except BaseException:   # a time-out, or a signal (Ctrl-C) while waiting: the server goes too
        stop_ui(proc)
        raise
    return proc, study_url(base, exp_id, parent_run_id, view)


def _wait_healthy(proc: subprocess.Popen, base: str, timeout_s: float, cmd: list[str]) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"mlflow ui exited with code {proc.returncode}: {' '.join(cmd)}")
        try:
            with urllib.request.urlopen(f"{base}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"mlflow ui did not answer on {base} within {timeout_s:.0f} s")
        time.sleep(0.3)


def is_server_uri(uri: str) -> bool:
    """An MLflow tracking server (``http(s)://``), whose UI is already served, rather than a store to open."""
    return uri.startswith(("http://", "https://"))


def study_url(base: str, exp_id: str, parent_run_id: str | None = None, view: str | None = None) -> str:
    """The runs table; with ``view`` that saved view of it, else with ``parent_run_id`` the study run's page."""
    url = f"{base}/#/experiments/{exp_id}/runs"
    if view:
        return f"{url}?{VIEW_PARAM}={view}"
    return f"{url}/{parent_run_id}" if parent_run_id else url


def success_view_state(parent_run_id: str) -> dict:
    """The runs table of one study's train runs (one per variant and training seed, each with the headline
    ``success_avg`` that ``log_evaluate`` puts on it), best first, with the success, variant and seed columns."""
    return {"searchFilter": f"tags.`{PARENT_TAG}` = '{parent_run_id}' and tags.stage = 'train'",
            "orderByKey": f"metrics.`{SUCCESS_AVG}`", "orderByAsc": False,
            "selectedColumns": [f"metrics.`{SUCCESS_AVG}`", "tags.`variant`", f"tags.`{TRAIN_SEED_TAG}`"]}


def save_success_view(tracker, parent_run_id: str) -> str:
    """Save the study's :func:`success_view_state` as a named view of its experiment (once: an existing one is
    left as the user may have edited it) and return its key, ``tgm-<parent run id>``."""
    key = f"tgm-{parent_run_id}"
    exp = _retry(tracker.client.get_experiment, tracker.experiment_id)
    if VIEW_TAG_PREFIX + key not in exp.tags:
        run = _retry(tracker.client.get_run, parent_run_id)
        now = int(time.time() * 1000)   # the envelope MLflow's "Views" menu reads: name, times, state as JSON text
        envelope = {"name": f"{run.info.run_name}: success by variant", "createdAt": now, "updatedAt": now,
                    "state": json.dumps(success_view_state(parent_run_id))}
        _retry(tracker.client.set_experiment_tag, tracker.experiment_id, VIEW_TAG_PREFIX + key,
               json.dumps(envelope))
    return key


def stop_ui(proc: subprocess.Popen | None, timeout_s: float = 10.0) -> None:
    """Stop the UI started by :func:`start_ui`: its whole process group (the server and its worker, which holds
    the socket and may outlive the server), SIGTERM and then, after ``timeout_s``, SIGKILL."""
    if proc is None:
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        deadline = time.monotonic() + timeout_s
        while _group_alive(proc) and time.monotonic() < deadline:
            time.sleep(0.1)
        if not _group_alive(proc):
            break
    proc.poll()


def _group_alive(proc: subprocess.Popen) -> bool:
    proc.poll()                                   # reap the leader so that only live members count
    try:
        os.killpg(proc.pid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:                      # pragma: no cover - a reused group id of another user
        return False
