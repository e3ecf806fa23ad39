"""tgm works inside the user's own MLflow and Prefect: lineage in MLflow's own terms (git commit tag, datasets),
secret names redacted but content keys kept, Prefect profiles respected, only idempotent calls retried, and a
registered policy that loads with plain ``mlflow.pyfunc`` in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mlflow_helpers import fresh_store
from mlflow_helpers import template_db as _template_db

from tgm.track import Tracker, is_secret_key
from tgm.track.mlflow_store import GIT_COMMIT_TAG, _is_transient, clean_tags
from tgm.track.stages import log_demos, log_replay

pytestmark = pytest.mark.integration
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def template_db(tmp_path_factory):
    return _template_db(tmp_path_factory)


@pytest.fixture
def store(template_db, tmp_path):
    return fresh_store(template_db, tmp_path / "store")


@pytest.mark.parametrize("name", ["api_key", "PREFECT_API_KEY", "AWS_SECRET_ACCESS_KEY", "AWS_ACCESS_KEY_ID",
                                  "private_key", "sshkey", "key", "hf_token", "MLFLOW_TRACKING_PASSWORD",
                                  "auth.header", "db.credentials"])
def test_secret_names_are_redacted(name):
    assert is_secret_key(name)
    assert clean_tags({name: "s3cr3t"})[name] == "[redacted]"


@pytest.mark.parametrize("name", ["content_key", "instance_key", "stage_key", "cache_key", "replay.keyframe_period",
                                  "samples/keyframe", "model.language_tokens", "keyframes", "monkey"])
def test_names_that_only_contain_key_are_kept(name):
    assert not is_secret_key(name)
    assert clean_tags({name: "abc123"})[name] == "abc123"


def test_stage_runs_keep_their_content_key_git_commit_and_log_datasets(store):
    tr = Tracker(store, "lineage")
    parent = tr.start_parent("ablation/smoke")
    demos = {"tasks": ["stack_cups"], "episodes_per_task": 1, "seed": 0, "image_size": 32,
             "content_hash": "d" * 64, "episodes": {"stack_cups": 1}}
    rid = log_demos(tr, parent, demos, "k" * 16)
    replay = {"strategy": "optimized", "content_hash": "r" * 64, "num_samples": 5}
    rid2 = log_replay(tr, parent, replay, "q" * 16, demos["content_hash"])
    run, run2 = tr.client.get_run(rid), tr.client.get_run(rid2)
    assert run.data.tags["content_key"] == "k" * 16                   # the link to the stage folder
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    assert run.data.tags[GIT_COMMIT_TAG] == sha and "git_commit" not in run.data.tags
    out = {d.dataset.name: d for d in run.inputs.dataset_inputs}
    assert out["demos"].dataset.digest == ("d" * 64)[:36]
    assert {t.key: t.value for t in out["demos"].tags}["content_hash"] == "d" * 64
    ins = {d.dataset.name: {t.key: t.value for t in d.tags} for d in run2.inputs.dataset_inputs}
    assert ins["demos"]["mlflow.data.context"] == "training"
    assert ins["replay/optimized"]["mlflow.data.context"] == "output"
    assert json.loads(out["demos"].dataset.profile)["content_hash"] == "d" * 64


def test_only_idempotent_calls_are_retried_on_time_outs():
    timeout = RuntimeError("HTTPConnectionPool: Read timed out")
    locked = RuntimeError("(sqlite3.OperationalError) database is locked")
    assert _is_transient(timeout) and not _is_transient(timeout, idempotent=False)
    assert _is_transient(locked) and _is_transient(locked, idempotent=False)


def _python(code: str, env: dict, cwd: Path) -> str:
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout.strip()


PROBE = ("import os; from tgm_flows.common import use_embedded_prefect; use_embedded_prefect(); "
         "from prefect.settings import get_current_settings as g; s = g(); "
         "print(os.environ.get('PREFECT_HOME', '-'), s.api.url or '-', sep='|')")


def test_a_prefect_profile_set_with_prefect_config_set_is_honoured(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    env.update(HOME=str(home), TGM_HOME=str(tmp_path / "tgm"))
    # nothing configured: the embedded defaults (PREFECT_HOME under TGM_HOME, ephemeral server)
    prefect_home, url = _python(PROBE, env, tmp_path).splitlines()[-1].split("|")
    assert prefect_home.startswith(str(tmp_path / "tgm")) and url == "-"
    # the user's own profile, written by Prefect's CLI: used as it is
    prefect = Path(sys.executable).with_name("prefect")
    r = subprocess.run([str(prefect), "config", "set", "PREFECT_API_URL=http://127.0.0.1:4299/api"], env=env,
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (home / ".prefect" / "profiles.toml").is_file()
    prefect_home, url = _python(PROBE, env, tmp_path).splitlines()[-1].split("|")
    assert prefect_home == "-" and url == "http://127.0.0.1:4299/api"


FRESH_PREDICT = """
import json, sys
import numpy as np
import mlflow.pyfunc
model = mlflow.pyfunc.load_model("models:/tgm-policy@champion")
k = np.array([[16, 0, 8], [0, 16, 8], [0, 0, 1]], np.float32)
ext = np.eye(4, dtype=np.float32); ext[:3, :3] = np.diag([1.0, -1.0, -1.0]); ext[2, 3] = 0.5
obs = {"rgb": np.full((1, 4, 16, 16, 3), 128, np.uint8), "depth": np.full((1, 4, 16, 16), 0.5, np.float32),
       "intrinsics": np.tile(k, (1, 4, 1, 1)), "extrinsics": np.tile(ext, (1, 4, 1, 1)),
       "gripper_open": np.ones((1, 1), np.float32)}
action = model.predict(obs, params={"instruction": "stack the cups"})
import tgm
print(json.dumps({"type": type(action).__name__, "shape": list(np.shape(action)), "dtype": str(action.dtype),
                  "finite": bool(np.isfinite(action).all()), "tgm": tgm.__file__,
                  "inputs": model.metadata.get_input_schema().input_names()}))
"""


def test_the_registered_champion_loads_with_plain_pyfunc_in_a_fresh_process(store, tmp_path):
    import numpy as np

    from tgm.config import ModelConfig
    from tgm.model.policy import TGMPolicyNet
    from tgm.track.mlflow_store import policy_requirements
    from tgm.train.loop import save_policy

    cfg = ModelConfig(widths=[8, 16], render={"image_size": 16, "stage2_image_size": 16}, transformer_layers=2)
    net = TGMPolicyNet(cfg)

    class _Study:           # what save_policy reads of an ExperimentConfig
        def model_dump(self, mode="json"):
            return {"model": cfg.model_dump(mode="json"), "replay": {"max_points": 512}}

    emb = {"stack the cups": np.zeros((1 + cfg.text_tokens, net.text_dim), np.float32)}
    ckpt = save_policy(tmp_path / "ckpt", net, _Study(), emb)
    tr = Tracker(store, "models")
    parent = tr.start_parent("p")
    rid = tr.start_child(parent, "train", "train/full", tags={"variant": "full"})
    tr.log_metrics(rid, {"success_avg": 50.0})
    tr.register_policy(rid, ckpt)
    tr.end(rid)
    tr.set_champion("tgm-policy")
    reqs = policy_requirements()
    assert not any(r.split("==")[0] == "tgm" for r in reqs) and any(r.startswith("torch") for r in reqs)

    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env.update(MLFLOW_TRACKING_URI=store, MLFLOW_REGISTRY_URI=store)
    out = json.loads(_python(FRESH_PREDICT, env, tmp_path).splitlines()[-1])
    assert out["type"] == "ndarray" and out["shape"] == [1, 8] and out["dtype"] == "float32" and out["finite"]
    assert "/code/tgm/" in out["tgm"]                  # the project's code came with the model (code_paths)
    assert out["inputs"] == ["rgb", "depth", "intrinsics", "extrinsics", "gripper_open"]


def test_cli_version_env_vars_in_help_and_tasks_uncut_in_a_pipe():
    from tgm.sim.tasks import TASK_NAMES

    def cli(*args):
        env = {**os.environ, "COLUMNS": "80"}
        r = subprocess.run([sys.executable, "-m", "tgm.cli", *args], cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        return r.stdout

    assert cli("--version").startswith("tgm ")
    assert "MLFLOW_TRACKING_URI" in cli("ablate", "--help").replace("\n", " ").replace("│", "")
    lines = cli("tasks").splitlines()                      # stdout is a pipe here
    assert [line.split("\t")[0] for line in lines] == list(TASK_NAMES)
