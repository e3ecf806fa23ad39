"""A real ``mlflow server`` on 127.0.0.1 as the tracking URI: a smoke ablation logs its runs, datasets and
artifacts (through the server's artifact proxy) there, and ``tgm ui`` prints the study's URL on that server."""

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
from cli_helpers import run_tgm, tgm_env

pytestmark = pytest.mark.integration
BIN = Path(sys.executable).parent
TINY = ["--preset", "tests", "--variants", "full"]   # ablations/presets/tests.yaml: every stage in seconds


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("mlflow_server")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"
    proc = subprocess.Popen([str(BIN / "mlflow"), "server", "--host", "127.0.0.1", "--port", str(port),
                             "--workers", "1", "--backend-store-uri", f"sqlite:///{d / 'mlflow.db'}",
                             "--artifacts-destination", str(d / "artifacts")],
                            env=env, stdout=open(d / "server.log", "w"), stderr=subprocess.STDOUT,
                            start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.time() + 180
    while True:
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    break
        except OSError:
            pass
        if proc.poll() is not None or time.time() > deadline:
            raise RuntimeError(f"mlflow server did not start: {(d / 'server.log').read_text()[-3000:]}")
        time.sleep(0.5)
    yield url, d
    os.killpg(proc.pid, 15)
    proc.wait(30)


def test_a_smoke_ablation_tracks_to_a_real_mlflow_server(server, tmp_path):
    url, d = server
    home = tmp_path / "home"
    p = run_tgm(["ablate", *TINY, "--experiment", "tgm-server"], tgm_env(home, MLFLOW_TRACKING_URI=url), 1500)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-5000:]
    assert not (home / ".tgm" / "mlflow.db").exists()          # nothing went to the embedded store
    from mlflow import MlflowClient

    c = MlflowClient(tracking_uri=url)
    exp = c.get_experiment_by_name("tgm-server")
    runs = {r.info.run_name: r for r in c.search_runs([exp.experiment_id], max_results=100)}
    assert {"ablation/tests", "demos", "replay/optimized", "train/full", "evaluate/full/rlbench/none"} <= set(runs)
    ev = runs["evaluate/full/rlbench/none"]
    out = json.loads(Path(c.download_artifacts(ev.info.run_id, "outcomes.json", str(tmp_path))).read_text())
    assert out["rows"] and list(out["fields"])[:2] == ["task", "setting"]
    assert any(Path(d / "artifacts").rglob("outcomes.json"))   # stored by the server's artifact proxy
    train = runs["train/full"]
    assert train.data.tags["content_key"] != "[redacted]" and "mlflow.source.git.commit" in train.data.tags
    assert {i.dataset.name for i in train.inputs.dataset_inputs} == {"replay/optimized"}
    assert "success_avg" in train.data.metrics


def test_tgm_ui_on_a_server_prints_the_study_url_there(server, tmp_path):
    url, _ = server
    p = run_tgm(["ui", "--experiment", "tgm-server", "--tracking-uri", url],
                tgm_env(tmp_path, MLFLOW_TRACKING_URI=url), 300)
    assert p.returncode == 0, p.stderr[-3000:]
    printed = p.stdout.strip().splitlines()[-1]
    assert printed.startswith(f"{url}/#/experiments/") and "/runs" in printed
