"""tgm.track: explicit-run-id MLflow logging against a real SQLite store, concurrency, redaction, models."""

from __future__ import annotations

import json
import multiprocessing as mp
import threading
from pathlib import Path

import pytest
from mlflow_helpers import fresh_store
from mlflow_helpers import template_db as _template_db

from tgm.track import Tracker, clean_params, flatten, is_secret_key
from tgm.track.mlflow_store import (
    MAX_PARAM_VAL,
    environment_params,
    redact_value,
    resolve_tracking_uri,
)

pytestmark = pytest.mark.integration

EXP = "concurrency"
N_PROC, N_THREADS, N_RUNS, N_STEPS = 3, 3, 4, 25


@pytest.fixture(scope="session")
def template_db(tmp_path_factory):
    return _template_db(tmp_path_factory)


@pytest.fixture
def store(template_db, tmp_path):
    return fresh_store(template_db, tmp_path / "store")


def test_secret_keys_and_flatten():
    assert is_secret_key("api_key") and is_secret_key("tracking.token") and is_secret_key("db_password")
    assert is_secret_key("AWS_SECRET_ACCESS_KEY") and is_secret_key("hf_token")
    assert not is_secret_key("replay.keyframe_period") and not is_secret_key("model.language_tokens")
    assert not is_secret_key("samples/keyframe")
    assert flatten({"a": {"b": {"c": 1}}, "d": [1, 2]}) == {"a.b.c": 1, "d": [1, 2]}
    p = clean_params({"x": "y" * 10000, "auth": {"password": "hunter2"}, "l": [1, "a"]})
    assert len(p["x"]) == MAX_PARAM_VAL and "truncated 10000 chars" in p["x"]
    assert p["auth.password"] == "[redacted]" and "hunter2" not in json.dumps(p)
    assert p["l"] == '[1, "a"]'
    assert redact_value("https://bob:pw@host:5000/x") == "https://[redacted]@host:5000/x"
    assert clean_params({"tracking": {"uri": "http://u:p@h"}})["tracking.uri"] == "http://[redacted]@h"


def test_environment_params_redact(monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_TOKEN", "tok")
    monkeypatch.setenv("TGM_HOME", "/somewhere")
    monkeypatch.setenv("PREFECT_API_KEY", "pk")
    env = environment_params()
    assert env["env.MLFLOW_TRACKING_TOKEN"] == "[redacted]" and env["env.PREFECT_API_KEY"] == "[redacted]"
    assert env["env.TGM_HOME"] == "/somewhere" and "env.python" in env


def test_uri_resolution(monkeypatch, tmp_path):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("TGM_HOME", str(tmp_path))
    assert resolve_tracking_uri() == f"sqlite:///{tmp_path.resolve()}/.tgm/mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert resolve_tracking_uri() == "http://127.0.0.1:5999"
    assert resolve_tracking_uri("sqlite:///x.db") == "sqlite:///x.db"


def _write_runs(uri: str, parent: str, proc: int) -> None:
    tracker = Tracker(uri, EXP)

    def work(thread: int) -> None:
        for r in range(N_RUNS):
            rid = tracker.start_child(parent, "evaluate", f"evaluate/p{proc}/t{thread}/r{r}",
                                      params={"cfg": {"proc": proc, "thread": thread, "run": r}},
                                      tags={"variant": f"v{proc}", "writer": f"{proc}-{thread}"})
            tracker.log_metric_series(rid, "loss", [(s, 1.0 / (s + 1)) for s in range(N_STEPS)])
            for s in range(3):
                tracker.log_metrics(rid, {"acc": s / 2, "succ": proc + thread + r}, step=s)
            tracker.end(rid)

    threads = [threading.Thread(target=work, args=(t,)) for t in range(N_THREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def test_concurrent_writers_lose_nothing(store):
    tracker = Tracker(store, EXP)          # schema + experiment exist before the writers start
    parent = tracker.start_parent("concurrency-study")
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_write_runs, args=(store, parent, p)) for p in range(N_PROC)]
    for p in procs:
        p.start()
    _write_runs(store, parent, N_PROC)     # and the parent process writes too, from threads
    for p in procs:
        p.join(300)
        assert p.exitcode == 0
    tracker.end(parent)

    runs = tracker.find_runs(parent_id=parent)
    expected = {f"evaluate/p{p}/t{t}/r{r}" for p in range(N_PROC + 1) for t in range(N_THREADS)
                for r in range(N_RUNS)}
    assert sorted(r.info.run_name for r in runs) == sorted(expected)
    for run in runs:
        assert run.info.status == "FINISHED"
        assert run.data.params["cfg.run"] in {str(r) for r in range(N_RUNS)}
        hist = tracker.client.get_metric_history(run.info.run_id, "loss")
        assert sorted(m.step for m in hist) == list(range(N_STEPS))
        assert len(tracker.client.get_metric_history(run.info.run_id, "acc")) == 3
    # no stray runs (e.g. a leaked fluent run) anywhere in the experiment
    assert len(tracker.find_runs()) == len(expected) + 1


def test_parent_child_config_and_artifacts(store, tmp_path):
    tracker = Tracker(store, "study")
    parent = tracker.start_parent("ablation-smoke", params={"preset": "smoke"}, tags={"prefect_flow_run_id": "f1"})
    with tracker.child(parent, "train", "train/full", tags={"variant": "full"}) as rid:
        tracker.log_config(rid, {"train": {"steps": 3}, "tracking": {"token": "s3cr3t"}})
        tracker.set_lineage(rid, input_hashes={"replay": "abc"}, flow_run_id="f1", variant="full", stage="train")
        tracker.log_environment(rid)
        import time as _time

        with tracker.system_metrics(rid, interval_s=0.5):
            _time.sleep(1.5)
        f = tmp_path / "manifest.json"
        f.write_text("{}")
        tracker.log_artifact(rid, f, "manifests")
    with pytest.raises(RuntimeError):
        with tracker.child(parent, "evaluate", "evaluate/full/rlbench/none") as rid2:
            raise RuntimeError("simulator crashed")
    run = tracker.client.get_run(rid)
    assert run.info.status == "FINISHED" and run.data.tags["mlflow.parentRunId"] == parent
    assert run.data.tags["input_hash/replay"] == "abc" and run.data.tags["stage"] == "train"
    assert run.data.params["tracking.token"] == "[redacted]"
    assert {"system/process_rss_mb", "system/process_cpu_percent", "system/cpu_utilization_percentage"} <= \
        set(run.data.metrics)
    assert run.data.tags["hardware"].startswith(("CPU (", "1x", "2x", "4x", "8x")) and "env.python" in run.data.params
    assert tracker.client.get_run(rid2).info.status == "FAILED"
    arts = {a.path for a in tracker.client.list_artifacts(rid)} | \
        {a.path for a in tracker.client.list_artifacts(rid, "manifests")}
    assert {"config.json", "manifests/manifest.json"} <= arts
    cfg = json.loads(Path(tracker.client.download_artifacts(rid, "config.json", str(tmp_path))).read_text())
    assert cfg["tracking"]["token"] == "[redacted]"
    assert tracker.latest_parent(finished=False).info.run_id == parent   # it still runs
    with pytest.raises(ValueError, match="unknown stage"):
        tracker.start_child(parent, "bogus")


def test_register_policy_and_champion(store, tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", store)
    monkeypatch.setenv("MLFLOW_REGISTRY_URI", store)
    tracker = Tracker(store, "models")
    parent = tracker.start_parent("p")
    versions = {}
    for variant, score in (("full", 0.7), ("full", 0.9), ("wo_ctm", 0.95)):
        rid = tracker.start_child(parent, "train", f"train/{variant}", tags={"variant": variant})
        ckpt = tmp_path / f"ckpt_{variant}_{score}"
        ckpt.mkdir()
        (ckpt / "config.json").write_text("{}")
        (ckpt / "model.safetensors").write_bytes(b"\0" * 16)
        tracker.log_metrics(rid, {"success_avg": score})
        mv = tracker.register_policy(rid, ckpt)
        versions[(variant, score)] = mv.version
        tracker.end(rid)
    v = tracker.set_champion("tgm-policy")
    assert v == str(versions[("full", 0.9)])
    assert str(tracker.client.get_model_version_by_alias("tgm-policy", "champion").version) == v
    files = {a.path for a in tracker.client.list_artifacts(rid, "policy")}
    assert "policy/MLmodel" in files
    arts = tracker.client.list_artifacts(rid, "policy/artifacts/" + ckpt.name)
    assert {Path(a.path).name for a in arts} == {"config.json", "model.safetensors"}

    # loading and predicting: tests/test_ecosystem.py, in a fresh process (code_paths replaces tgm modules)


def test_the_demos_run_carries_each_tasks_tags_and_the_report_reads_them(tmp_path):
    """Reports group tasks by what the study logged (Table III's dark-object tasks), not by the simulator's code."""
    from tgm.track import Tracker
    from tgm.track import contract as c
    from tgm.track.stages import log_demos
    from tgm_reports.study import load_study

    t = Tracker(f"sqlite:///{tmp_path / 'mlflow.db'}", "tags")
    parent = t.start_parent(c.study_run_name("tags"))
    manifest = {"tasks": ["stack_cups", "open_drawer", "setup_chess"], "episodes_per_task": 1, "seed": 0,
                "image_size": 16, "content_hash": "h", "episodes": {}}
    log_demos(t, parent, manifest, "dk")
    t.end(parent)
    study = load_study("tags", f"sqlite:///{tmp_path / 'mlflow.db'}", parent)
    assert sorted(study.tasks_tagged("dark_objects")) == ["setup_chess", "stack_cups"]
    assert "open_drawer" not in study.task_tags
