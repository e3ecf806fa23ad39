"""The deployment path, exactly as a researcher uses it: a real Prefect server on 127.0.0.1, a process work pool,
`prefect deploy --all` from prefect.yaml, a worker, `prefect deployment run 'ablation/tgm'`; the flow run
completes and its MLflow runs exist."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, timeout: float) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            time.sleep(1)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


def test_prefect_deploy_and_deployment_run_against_a_real_server(tmp_path):
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_", "MLFLOW_"))}
    env.update(PREFECT_HOME=str(tmp_path / "prefect"), PREFECT_API_URL=f"http://127.0.0.1:{port}/api",
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1", TGM_HOME=str(tmp_path / "home"),
               TGM_CACHE=str(tmp_path / "cache"), PATH=f"{BIN}:{env.get('PATH', '')}")
    (tmp_path / "prefect").mkdir()
    logs = open(tmp_path / "server.log", "w")
    server = subprocess.Popen([str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                              env=env, stdout=logs, stderr=subprocess.STDOUT, start_new_session=True)
    worker = None
    try:
        _wait_http(f"http://127.0.0.1:{port}/api/health", 180)

        def prefect(*args, timeout=300):
            p = subprocess.run([str(BIN / "prefect"), "--no-prompt", *args], cwd=ROOT, env=env,
                               capture_output=True, text=True, timeout=timeout)
            assert p.returncode == 0, f"prefect {' '.join(args)} failed:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
            return p.stdout

        prefect("work-pool", "create", "tgm-process", "--type", "process")
        out = prefect("deploy", "--all")
        assert "ablation/tgm" in out and "report/tgm" in out
        # the worker runs in a folder of its own: the flows load from the installed package
        worker = subprocess.Popen([str(BIN / "prefect"), "worker", "start", "--pool", "tgm-process"], cwd=tmp_path,
                                  env=env, stdout=open(tmp_path / "worker.log", "w"), stderr=subprocess.STDOUT,
                                  start_new_session=True)
        # the flow's one parameter: a StudySpec (tgm_flows.spec), as a mapping
        params = {"spec": {"preset": "tests", "variants": ["full"], "experiment": "tgm-deploy-test",
                           "runner": "dask-local", "overrides": ["eval.episodes=1"]}}
        out = prefect("deployment", "run", "ablation/tgm", "--params", json.dumps(params), "--watch",
                      "--watch-timeout", "1200", timeout=1300)
        assert "Completed" in out, out[-3000:]
        from mlflow import MlflowClient

        client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'home' / '.tgm' / 'mlflow.db'}")
        exp = client.get_experiment_by_name("tgm-deploy-test")
        runs = {r.info.run_name: r for r in client.search_runs([exp.experiment_id], max_results=100)}
        assert {"ablation/tests", "demos", "replay/optimized", "train/full", "evaluate/full/rlbench/none"} <= set(runs)
        # the deployment run honoured the runner parameter, as `tgm ablate --runner dask-local` does
        assert runs["ablation/tests"].data.tags["task_runner"] == "DaskTaskRunner"
    finally:
        for p in (worker, server):
            if p is not None:
                try:
                    os.killpg(p.pid, 15)
                    p.wait(timeout=30)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    os.killpg(p.pid, 9)
