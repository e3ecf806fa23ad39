"""Reliability (issue 16), one test per defect, on real components (a real Prefect server, shared by the file's
commands, and Prefect's temporary server for the tests of that path; a SQLite MLflow store, real files and
processes) at below-smoke scale: concurrent runs are refused, bad values are refused before
any work, corrupt data is named, nothing hangs, killed runs do not stay RUNNING, --refresh recomputes, names and
secrets do not escape."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from cli_helpers import run_group, run_tgm
from cli_helpers import tgm_env as _env

from tgm.track.contract import PARENT_STAGE

ROOT = Path(__file__).resolve().parent.parent
# the smallest study that runs every stage (ablations/presets/tests.yaml), one variant
TINY = ["--preset", "tests", "--variants", "full"]


def _tgm(home: Path, *args, timeout=900, ephemeral=False) -> subprocess.CompletedProcess:
    """``tgm *args`` on this worker's shared Prefect server, or (``ephemeral``) on the embedded defaults."""
    return run_tgm(args, _env(home, ephemeral), timeout)


def _start(home: Path, *args, new_session: bool = False, ephemeral: bool = False) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tgm.cli", *args], cwd=ROOT, env=_env(home, ephemeral),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=new_session)


def _result(p) -> dict:
    out = p.stdout
    assert p.returncode == 0, f"exit {p.returncode}\n{out[-2000:]}\n{p.stderr[-5000:]}"
    return json.loads(out[out.index("{"):])


def _refused(p, *needles):
    """Exit 2 with a one-line error naming what is wrong, never a traceback."""
    assert p.returncode == 2, f"exit {p.returncode}\n{p.stdout[-1500:]}\n{p.stderr[-3000:]}"
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    for n in needles:
        assert n in p.stderr, (n, p.stderr[-2000:])


def _client(home: Path):
    from mlflow import MlflowClient

    return MlflowClient(tracking_uri=f"sqlite:///{home / '.tgm' / 'mlflow.db'}")


def _runs(home: Path, experiment="tgm-tests"):
    c = _client(home)
    exp = c.get_experiment_by_name(experiment)
    return c.search_runs([exp.experiment_id], "", max_results=1000) if exp else []


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    home = tmp_path_factory.mktemp("tgm_home")
    return home, _result(_tgm(home, "ablate", *TINY))


# ------------------------------------------------------------------ (2) values outside their range, refused first
BAD_SETS = ["train.steps=0", "train.steps=-5", "train.batch_size=0", "train.lr=-1", "train.lr=.nan",
            "train.checkpoint_every=0", "model.widths=[]", "eval.workers=0", "replay.max_points=-1",
            "sim.image_size=0", "train.steps=[1,", "train.steps=true", "model.widths=[16,0]", "demos.tasks=[]"]


@pytest.mark.parametrize("bad", BAD_SETS)
def test_an_out_of_range_or_malformed_set_is_refused_with_exit_2_before_any_work(tmp_path, bad):
    p = _tgm(tmp_path, "ablate", "--preset", "smoke", "--set", bad, timeout=120)
    _refused(p, bad.split("=")[0])
    assert not (tmp_path / ".tgm" / "work").exists() and not (tmp_path / ".tgm" / "mlflow.db").exists()


def test_every_generated_invalid_config_value_is_a_config_error_naming_its_key():
    """Property over the whole schema: for every constrained numeric or list key, any value outside its range
    (and NaN, infinities, wrong types) is a ConfigError naming the key, through the --set text path."""
    hypothesis = pytest.importorskip("hypothesis")
    import annotated_types as at
    import yaml
    from hypothesis import strategies as st

    from tgm.config import ConfigError, ExperimentConfig, load_config

    def leaves(model, prefix=""):
        for name, f in model.model_fields.items():
            ann = f.annotation
            if isinstance(ann, type) and issubclass(ann, ExperimentConfig.__mro__[1]):
                yield from leaves(ann, f"{prefix}{name}.")
            else:
                yield f"{prefix}{name}", f

    def invalid(field):
        meta = list(field.metadata)
        ann = field.annotation
        outs = []
        for m in meta:
            if isinstance(m, at.Ge):
                outs.append(st.integers(max_value=int(m.ge) - 1) if ann is int else
                            st.floats(max_value=float(m.ge), exclude_max=True, allow_nan=False))
            if isinstance(m, at.Gt):
                outs.append(st.integers(max_value=int(m.gt)) if ann is int else
                            st.floats(max_value=float(m.gt), allow_nan=False))
            if isinstance(m, at.Le):
                outs.append(st.floats(min_value=float(m.le), exclude_min=True, allow_nan=False, allow_infinity=False))
            if isinstance(m, at.Lt):
                outs.append(st.floats(min_value=float(m.lt), allow_nan=False, allow_infinity=False))
            if isinstance(m, at.MinLen) and m.min_length > 0:
                outs.append(st.just([]))
        if ann is float and outs:
            outs.append(st.sampled_from([float("nan"), float("inf"), float("-inf"), "many"]))
        if ann is int and outs:
            outs.append(st.sampled_from([1.5, "many", [1]]))
        return st.one_of(outs) if outs else None

    cases = {k: s for k, f in leaves(ExperimentConfig) if (s := invalid(f)) is not None}
    assert {"train.steps", "train.lr", "model.widths", "sim.image_size", "eval.workers"} <= set(cases)
    strategy = st.sampled_from(sorted(cases)).flatmap(lambda k: cases[k].map(lambda v: (k, v)))

    @hypothesis.settings(max_examples=300, deadline=None, derandomize=True)
    @hypothesis.given(strategy)
    def refused(case):
        key, value = case
        text = yaml.safe_dump(value, default_flow_style=True).removesuffix("\n...\n").strip()
        with pytest.raises(ConfigError, match=key.split(".")[-1]):
            load_config("smoke", "full", [f"{key}={text}"])

    refused()


def test_bad_cli_options_are_refused_with_exit_2(tmp_path):
    for args, needle in [(["demos", "generate", "--image-size", "-4", "--out", str(tmp_path / "d")], "image_size"),
                         (["demos", "generate", "--episodes", "0", "--out", str(tmp_path / "d")], "--episodes"),
                         (["eval", "--policy", "random", "--episodes", "0", "--out", str(tmp_path / "e")], "--episodes"),
                         (["eval", "--policy", "random", "--workers", "0", "--out", str(tmp_path / "e")], "--workers")]:
        _refused(_tgm(tmp_path, *args, timeout=120), needle)
    assert not (tmp_path / "d").exists()


def test_a_demo_worker_that_dies_ends_the_command_instead_of_hanging(tmp_path):
    import psutil

    p = _start(tmp_path, "demos", "generate", "--tasks", "meat_off_grill", "--episodes", "20", "--workers", "2",
               "--image-size", "32", "--out", str(tmp_path / "demos"))
    victim, deadline = None, time.monotonic() + 120
    while victim is None and time.monotonic() < deadline:
        kids = [c for c in psutil.Process(p.pid).children() if "resource_tracker" not in " ".join(c.cmdline())]
        victim = kids[0] if len(kids) >= 2 else None
        time.sleep(0.5)
    assert victim is not None, "no demo workers started"
    time.sleep(3)
    victim.kill()   # as the simulator's std::bad_alloc abort does
    try:
        out, err = p.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("tgm demos generate waited forever for a dead worker")
    assert p.returncode == 2 and "worker process died" in err, err[-2000:]


# ------------------------------------------------------------------ (6) --refresh recomputes the stage from scratch
def test_refresh_evaluate_recomputes_every_episode_and_refresh_train_restarts_at_step_0(study):
    home, first = study
    res = _result(_tgm(home, "ablate", *TINY, "--refresh", "evaluate"))
    assert res["stages"]["evaluate/full/rlbench"] == "ran" and res["stages"]["train/full"] == "cached"
    folder = next((home / ".tgm" / "work" / "evaluate").glob("full-rlbench-*"))
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["summary"]["new_episodes"] == 2 and manifest["summary"]["resumed_episodes"] == 0
    assert len((folder / "episodes.jsonl").read_text().splitlines()) == 2
    res = _result(_tgm(home, "ablate", *TINY, "--refresh", "train"))
    assert res["stages"]["train/full"] == "ran"
    train = json.loads(next((home / ".tgm" / "work" / "train").glob("full-*/manifest.json")).read_text())
    assert train["resumed_from_step"] == 0


def test_an_unknown_refresh_stage_is_refused_before_any_server_starts(tmp_path):
    # the embedded defaults, so the temporary server's database would be in this home had one started
    p = _tgm(tmp_path, "ablate", "--preset", "smoke", "--refresh", "bogus", timeout=120, ephemeral=True)
    _refused(p, "bogus", "valid")
    assert not (tmp_path / ".tgm" / "prefect" / "prefect.db").exists()


# ------------------------------------------------------------------ (7) names never escape their folders
@pytest.mark.parametrize("args", [["--experiment", "../../x"], ["--experiment", "a/b"], ["--preset", "../presets/smoke"],
                                  ["--set", "tracking.experiment=.."], ["--variants", "../full"]])
def test_names_that_would_escape_their_folder_are_refused(tmp_path, args):
    p = _tgm(tmp_path, "ablate", *(["--preset", "smoke"] if args[0] != "--preset" else []), *args, timeout=120)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert not (tmp_path / ".tgm" / "work").exists()


def test_deployment_parameters_are_checked_by_the_flows_themselves(tmp_path):
    from tgm_flows.ablation import AblationParameterError, ablation, report

    # a deployment passes the StudySpec as a mapping: the flow validates it itself
    with pytest.raises(AblationParameterError, match="not a valid name"):
        ablation.fn({"preset": "smoke", "experiment": "../../x", "work_dir": str(tmp_path / "w")})
    with pytest.raises(AblationParameterError, match="not a valid name"):
        report.fn(experiment="../x", out_dir=str(tmp_path / "r"))
    with pytest.raises(AblationParameterError, match="not a valid name"):
        ablation.fn({"preset": "../presets/smoke", "work_dir": str(tmp_path / "w")})
    with pytest.raises(AblationParameterError, match="presett: Extra inputs"):
        ablation.fn({"preset": "smoke", "presett": "quick"})
    assert not (tmp_path / "w").exists()


# ------------------------------------------------------------------ (1) one study at a time per work folder / store
def test_two_concurrent_studies_on_one_fresh_store_and_work_folder_one_refuses_cleanly(tmp_path, study):
    a, b = _start(tmp_path, "ablate", *TINY), _start(tmp_path, "ablate", *TINY)
    outs = [(p, *p.communicate(timeout=900)) for p in (a, b)]
    codes = sorted(p.returncode for p, _, _ in outs)
    assert codes == [0, 2], [(p.returncode, err[-1500:]) for p, _, err in outs]
    loser = next(err for p, _, err in outs if p.returncode == 2)
    assert "in use by another run: pid" in loser and "Traceback" not in loser
    # the winner's records are exactly one run's: 2 planned episodes, the same tables as a run alone
    folder = next((tmp_path / ".tgm" / "work" / "evaluate").glob("full-rlbench-*"))
    assert len((folder / "episodes.jsonl").read_text().splitlines()) == 2
    home, first = study
    import re

    def cells(path: Path) -> str:   # the table without its wall-clock column (seconds differ run to run)
        return re.sub(r"\b\d+(\.\d+)? s\b", "<s>", path.read_text())

    solo = Path(first["report_dir"]) / "tables" / "table1_rlbench.csv"
    assert cells(tmp_path / ".tgm" / "work" / "reports" / "tgm-tests" / "tables" / "table1_rlbench.csv") \
        == cells(solo)


def test_a_fresh_sqlite_store_opened_by_two_processes_at_once_is_created_once(tmp_path):
    code = ("import sys; from tgm.track import Tracker; t = Tracker(sys.argv[1], 'race'); "
            "t.end(t.start_parent('p'))")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    procs = [subprocess.Popen([sys.executable, "-c", code, uri], cwd=ROOT, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0, 0], [e[-1500:] for e in errs]


def test_a_second_tgm_train_on_the_same_folder_is_refused_naming_the_holder(tmp_path):
    from tgm.core.lock import LockBusy, exclusive
    from tgm.core.stage import owned

    out = tmp_path / "train" / "full-abc"
    with owned(out):
        code = f"from tgm.core.stage import owned\nwith owned({str(out)!r}):\n    pass\n"
        p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode != 0 and f"pid {os.getpid()}" in p.stderr and "LockBusy" in p.stderr
        with exclusive(out.parent / f".{out.name}.lock", "again"):   # re-entrant in its own process
            pass
    with pytest.raises(LockBusy, match="in use"):
        with subprocess.Popen([sys.executable, "-c", code.replace("pass", "import time; time.sleep(30)")],
                              cwd=ROOT) as holder:
            time.sleep(8)
            try:
                with owned(out):
                    pass
            finally:
                holder.kill()


# ------------------------------------------------------------------ (5) killed runs end KILLED / FAILED
def _wait_for(path_glob: Path, pattern: str, timeout: float = 600):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if list(path_glob.glob(pattern)) if path_glob.exists() else []:
            return
        time.sleep(0.5)
    raise AssertionError(f"{pattern} never appeared in {path_glob}")


def test_sigterm_ends_the_study_within_10_s_with_its_children_and_marks_its_runs_killed(tmp_path, study):
    import psutil

    # the embedded defaults: Prefect's temporary server is one of the children that must end
    p = _start(tmp_path, "ablate", *TINY, "--set", "train.steps=400", "--set", "train.checkpoint_every=10",
               ephemeral=True)
    _wait_for(tmp_path / ".tgm" / "work" / "train", "full-*/checkpoints")   # in training: its first checkpoint
    kids = psutil.Process(p.pid).children(recursive=True)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    p.communicate(timeout=60)
    assert time.monotonic() - t0 < 10, f"took {time.monotonic() - t0:.1f} s"
    time.sleep(1)
    assert not [k for k in kids if k.is_running() and k.status() != psutil.STATUS_ZOMBIE]
    runs = _runs(tmp_path)
    assert runs and not [r.info.run_name for r in runs if r.info.status == "RUNNING"]
    parent = next(r for r in runs if r.data.tags.get("stage") == "study")
    assert parent.info.status == "KILLED"


def test_the_tests_timeout_kills_a_commands_whole_process_group():
    import psutil

    code = ("import subprocess, sys, time; c = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)']);"
            " print(c.pid, flush=True); time.sleep(120)")
    with pytest.raises(subprocess.TimeoutExpired) as e:
        run_group([sys.executable, "-c", code], None, timeout=3)
    child = int(e.value.output.split()[0])            # a grandchild like tgm's Prefect server or workers
    time.sleep(0.5)
    assert not psutil.pid_exists(child) or psutil.Process(child).status() == psutil.STATUS_ZOMBIE


def test_runs_of_a_study_killed_outright_are_failed_by_the_next_and_report_uses_the_newest_finished(study):
    home, first = study
    p = _start(home, "ablate", *TINY, "--set", "train.steps=400", "--set", "train.checkpoint_every=100",
               new_session=True)
    _wait_for(home / ".tgm" / "work" / "train", "full-*/checkpoints")   # in training (after the first run's folder)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and len(list((home / ".tgm" / "work" / "train").glob("full-*"))) < 2:
        time.sleep(0.5)
    time.sleep(2)
    os.killpg(p.pid, signal.SIGKILL)   # kill -9 of the whole study: nothing can mark its runs
    p.wait()
    runs = _runs(home)
    killed = next(r for r in runs if r.data.tags.get("stage") == "study" and r.info.status == "RUNNING")
    newest_finished = max((r for r in runs if r.data.tags.get("stage") == "study" and r.info.status == "FINISHED"),
                          key=lambda r: r.info.start_time)
    assert killed.info.start_time > newest_finished.info.start_time
    out = home / "report"
    r = _tgm(home, "report", "--experiment", "tgm-tests", "--out", str(out), timeout=300)
    assert r.returncode == 0 and newest_finished.info.run_id in r.stderr, r.stderr[-2000:]
    assert newest_finished.info.run_id in (out / "report.md").read_text()
    _result(_tgm(home, "ablate", *TINY))   # the next study marks the dead one's runs FAILED
    after = _client(home).get_run(killed.info.run_id)
    assert after.info.status == "FAILED" and "writer process was gone" in after.data.tags["tgm.ended_by"]


# ------------------------------------------------------------------ (4) time limits: hung episodes, stages, servers
def test_a_hung_episode_is_killed_with_its_worker_and_recorded_as_sim_hang(tmp_path, monkeypatch):
    from tgm.evaluate.suites import evaluate

    (tmp_path / "hanging_policy_mod.py").write_text(textwrap.dedent("""
        import time
        from tgm.evaluate.policies import RandomPolicy

        class Hanging(RandomPolicy):   # test only: the policy stalls on one seed, as a hung simulator would
            def __init__(self, hang_episode_seed_offset):
                super().__init__(reachable_only=False)
                self.offset = hang_episode_seed_offset

            def reset(self, env_info):
                super().reset(env_info)
                if env_info["seed"] % 1000 == self.offset:
                    time.sleep(3600)
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    from tgm.evaluate.plan import plan_episodes

    specs, _ = plan_episodes("rlbench", ["stack_blocks"], ["none"], 3, 1, "test", 0)
    t0 = time.monotonic()
    s = evaluate("hanging_policy_mod:Hanging", "rlbench", ["stack_blocks"], None, episodes=3, repeats=1, workers=2,
                 out_dir=tmp_path / "run", progress=False, max_actions=2, episode_timeout_s=25,
                 policy_kwargs={"hang_episode_seed_offset": specs[1]["seed"] % 1000})
    assert time.monotonic() - t0 < 300
    recs = [json.loads(x) for x in (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()]
    assert len(recs) == 3 and s["complete"] and s["sim_hangs"] == 1
    hung = next(r for r in recs if r["seed"] == specs[1]["seed"])
    assert hung["failure_cause"] == "sim_hang" and "wall-clock limit" in hung["error"]
    assert all(r["failure_cause"] != "sim_hang" for r in recs if r is not hung)


def test_a_stage_past_its_time_limit_is_killed():
    import psutil

    from tgm_flows.common import StageTimeout, run_isolated

    before = {c.pid for c in psutil.Process().children(recursive=True)}
    t0 = time.monotonic()
    with pytest.raises(StageTimeout, match="limit of 3 s"):
        run_isolated(time.sleep, 600, timeout_s=3)
    assert time.monotonic() - t0 < 30
    left = [c for c in psutil.Process().children(recursive=True) if c.pid not in before and c.is_running()
            and c.status() != psutil.STATUS_ZOMBIE]
    assert not left


def test_a_dead_tracking_server_is_reported_within_30_s(tmp_path):
    for args in (["ablate", "--preset", "smoke", "--tracking-uri", "http://127.0.0.1:9"],
                 ["report", "--experiment", "tgm-smoke", "--out", str(tmp_path / "r"),
                  "--tracking-uri", "http://127.0.0.1:9"]):
        t0 = time.monotonic()
        p = _tgm(tmp_path, *args, timeout=120)
        assert time.monotonic() - t0 < 30
        _refused(p, "does not answer")


def test_a_mistyped_sqlite_uri_creates_no_folder_or_database(tmp_path):
    for uri in (f"sqlite:///{tmp_path}/typo-folder/mlflow.db", f"sqlite://{tmp_path}/mlflow.db"):
        p = _tgm(tmp_path, "report", "--experiment", "tgm-smoke", "--out", str(tmp_path / "r"), "--tracking-uri", uri,
                 timeout=120)
        assert p.returncode == 2, p.stderr[-2000:]
    assert not (tmp_path / "typo-folder").exists() and not (tmp_path / "mlflow.db").exists()


# ------------------------------------------------------------------ (8) credentials are never stored in plain text
def test_secret_looking_names_and_values_are_redacted_and_plain_ones_kept():
    from tgm.track.mlflow_store import clean_params, is_secret_key, redact_value

    for k in ("SECRETKEY", "AWS_SECRET_ACCESS_KEY", "ACCESSKEY", "PASSPHRASE", "PWD", "db_password", "api-token",
              "MLFLOW_TRACKING_TOKEN"):
        assert is_secret_key(k), k
    for k in ("train.steps", "model.text_tokens", "model.language_tokens", "demos.tasks", "eval.max_actions"):
        assert not is_secret_key(k), k
    v = "http://alice:s3cr3t@host:5000/path?token=abc123&run=7&X-Amz-Signature=ff00"
    red = redact_value(v)
    assert "s3cr3t" not in red and "abc123" not in red and "ff00" not in red and "run=7" in red and "host:5000" in red
    assert clean_params({"x": {"passphrase": "p1"}, "uri": v}) == {"x.passphrase": "[redacted]", "uri": red}


def test_credentials_reach_prefect_parameters_only_as_environment_references():
    from tgm.track.secrets import hide, hide_overrides, reveal

    uri = "http://alice:s3cr3t@127.0.0.1:5000"
    ref = hide(uri)
    assert "s3cr3t" not in ref and ref.startswith("${env:TGM_SECRET_") and reveal(ref) == uri
    sets = hide_overrides(["train.steps=3", "tracking.uri=https://bob:hunter2@h/x", "x.api_token=abc"])
    assert sets[0] == "train.steps=3" and not any("hunter2" in s or "abc" in s.split("=", 1)[1] for s in sets[1:])
    assert reveal(sets) == ["train.steps=3", "tracking.uri=https://bob:hunter2@h/x", "x.api_token=abc"]
    assert hide("http://127.0.0.1:5000") == "http://127.0.0.1:5000"


def test_a_study_on_a_tracking_server_with_credentials_stores_them_nowhere(tmp_path):
    """End to end: a real MLflow server, a URI with a password; neither Prefect's database, MLflow's store and
    artifacts nor the output hold the password. (The embedded defaults, so Prefect's database is in this home; the
    default suite's complete study on Prefect's temporary server, with test_flows.py's module study.)"""
    from tgm.track.ui import free_port, start_ui, stop_ui

    store = f"sqlite:///{tmp_path / 'server' / 'mlflow.db'}"
    (tmp_path / "server").mkdir()
    proc, _ = start_ui(store, port=free_port(), experiment="tgm-smoke")
    try:
        port = proc.args[proc.args.index("--port") + 1]
        p = _tgm(tmp_path, "ablate", *TINY, "--tracking-uri", f"http://alice:Pa55w0rd-zz@127.0.0.1:{port}",
                 ephemeral=True)
        res = _result(p)
        assert "Pa55w0rd-zz" not in p.stdout + p.stderr and res["failures"] == {}
    finally:
        stop_ui(proc)
    leaks = [f for f in list(tmp_path.rglob("*")) if f.is_file() and b"Pa55w0rd-zz" in f.read_bytes()]
    assert not leaks, leaks


# ------------------------------------------------------------------ (3) corrupt data is named, never used
@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    env = {**os.environ, "TGM_CACHE": str(d / "cache")}
    for args in (["demos", "generate", "--tasks", "meat_off_grill", "--episodes", "2", "--workers", "2",
                  "--image-size", "32", "--out", str(d / "demos")],
                 ["replay", "build", "--demos", str(d / "demos"), "--strategy", "optimized", "--checkers", "none",
                  "--preset", "smoke", "--set", "sim.image_size=32", "--out", str(d / "replay")]):
        p = subprocess.run([sys.executable, "-m", "tgm.cli", *args], cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
    return d


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _train(d: Path, replay_dir: Path, out: Path):
    return subprocess.run([sys.executable, "-m", "tgm.cli", "train", "--preset", "smoke", "--replay", str(replay_dir),
                           "--out", str(out), "--set", "train.steps=2", "--set", "train.success_check_every=0"],
                          cwd=ROOT, env={**os.environ, "TGM_CACHE": str(d / "cache"), "TGM_HOME": str(d)},
                          capture_output=True, text=True, timeout=600)


def test_a_flipped_or_truncated_replay_file_is_named_and_never_trained_on(replay, tmp_path):
    r = _copy(replay / "replay", tmp_path / "flipped")
    chunk = sorted((r / "obs").glob("obs_*.xyz.npy"))[0]
    data = bytearray(chunk.read_bytes())
    data[-4096:] = bytes(b ^ 0xFF for b in data[-4096:])
    chunk.write_bytes(bytes(data))
    p = _train(replay, r, tmp_path / "t1")
    _refused(p, chunk.name, "checksum")
    assert not (tmp_path / "t1" / "manifest.json").exists()
    r = _copy(replay / "replay", tmp_path / "truncated")
    for f in (r / "samples.npz", sorted((r / "obs").glob("obs_*.off.npy"))[0]):
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    _refused(_train(replay, r, tmp_path / "t2"), "samples.npz", "truncated")


def test_a_bad_policy_folder_is_one_line_naming_the_file(replay, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    args = ["eval", "--tasks", "meat_off_grill", "--episodes", "1", "--repeats", "1", "--workers", "1",
            "--max-actions", "1", "--out", str(tmp_path / "e")]
    _refused(_tgm(tmp_path, *args, "--policy", str(empty), timeout=300), "not a policy folder")
    bad = tmp_path / "bad"
    bad.mkdir()
    for name in ("policy.json", "model.safetensors", "text.safetensors"):
        (bad / name).write_text("{not json")
    _refused(_tgm(tmp_path, *args, "--policy", str(bad), timeout=300), "policy.json")


def test_a_truncated_checkpoint_is_named_on_load(tmp_path):
    import torch

    from tgm.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint

    net = torch.nn.Linear(3, 2)
    w = save_checkpoint(tmp_path, 5, net, {"a": 1})
    w.write_bytes(w.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match=w.name):
        load_checkpoint(tmp_path, torch.nn.Linear(3, 2))
    (tmp_path / "latest.json").write_text("{")
    with pytest.raises(CheckpointError, match="latest.json"):
        load_checkpoint(tmp_path)


def test_demos_verify_fails_on_a_missing_index(replay, tmp_path):
    store = _copy(replay / "demos", tmp_path / "demos")
    (store / "index.json").unlink()
    p = _tgm(tmp_path, "demos", "verify", str(store), timeout=300)
    assert p.returncode == 1 and "index.json" in p.stdout, p.stdout[-2000:]


# ------------------------------------------------------------------ (9) minor
@pytest.mark.parametrize("when", ["serving", "starting"])
def test_sigterm_to_tgm_ui_stops_its_mlflow_server(tmp_path, when):
    """SIGTERM once the URL is printed, or while the server is still starting: tgm ui and every process it
    started (the server and its worker, in their own session) end within 10 s."""
    import psutil

    from tgm.track.ui import free_port

    port = free_port()
    (tmp_path / "store").mkdir()
    p = _start(tmp_path, "ui", "--experiment", "tgm-smoke", "--port", str(port),
               "--tracking-uri", f"sqlite:///{tmp_path / 'store' / 'mlflow.db'}")
    started = []
    if when == "serving":
        line = p.stdout.readline()   # the URL, once the server answers
        assert f":{port}/" in line, (line, p.stderr.read() if p.poll() is not None else "")
        started = psutil.Process(p.pid).children(recursive=True)
    else:
        deadline = time.monotonic() + 60
        while not started and time.monotonic() < deadline:   # the server process exists, its port not yet open
            started = psutil.Process(p.pid).children(recursive=True)
            time.sleep(0.05)
    assert started, "tgm ui started no server"
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    p.wait(timeout=30)
    assert time.monotonic() - t0 < 10
    gone, alive = psutil.wait_procs(started, timeout=max(0.1, 10 - (time.monotonic() - t0)))
    assert not alive, f"still running 10 s after SIGTERM: {[a.cmdline()[:3] for a in alive]}"


def test_a_tracking_failure_is_recorded_in_the_stage_folder_and_the_study_still_completes(tmp_path):
    # the experiment's artifact folder is a file: every artifact upload fails (as a full or broken disk would)
    (tmp_path / ".tgm" / "mlartifacts").mkdir(parents=True)
    (tmp_path / ".tgm" / "mlartifacts" / "tgm-tests").write_text("not a folder")
    p = _tgm(tmp_path, "ablate", *TINY)
    assert p.returncode == 1, p.stderr[-3000:]   # reported as failures, not a crashed flow
    res = json.loads(p.stdout[p.stdout.index("{"):])
    assert set(res["stages"].values()) == {"ran"} and any(k.startswith("tracking/") for k in res["failures"])
    folder = next((tmp_path / ".tgm" / "work" / "evaluate").glob("full-rlbench-*"))
    assert (folder / "tracking_error.json").exists()
    assert len((folder / "episodes.jsonl").read_text().splitlines()) == 2   # the stage's result is kept
    assert not [r for r in _runs(tmp_path) if r.info.status == "RUNNING"]
    study_run = next(r for r in _runs(tmp_path) if r.data.tags.get("stage") == PARENT_STAGE)
    failed = {r.info.run_name for r in _runs(tmp_path) if r.info.status == "FAILED"}
    assert failed, "the failed uploads left partial runs (the case the sync must not duplicate)"

    # the disk is repaired: tgm report logs what failed onto the same study run, once, then compiles from MLflow
    (tmp_path / ".tgm" / "mlartifacts" / "tgm-tests").unlink()
    p = _tgm(tmp_path, "report", "--experiment", "tgm-tests", "--out", str(tmp_path / "rep"))
    assert p.returncode == 0, p.stderr[-3000:]
    assert "logged onto study run" in p.stderr
    work = tmp_path / ".tgm" / "work"
    assert not list(work.glob("*/*/tracking_error.json")) and list(work.glob("*/*/tracking_synced.json"))
    runs = [r for r in _runs(tmp_path) if r.data.tags.get("mlflow.parentRunId") == study_run.info.run_id]
    names = [r.info.run_name for r in runs]
    assert len(names) == len(set(names)), names                   # nothing logged twice
    assert all(r.info.status == "FINISHED" for r in runs), [(r.info.run_name, r.info.status) for r in runs]
    ev = next(r for r in runs if r.data.tags.get("stage") == "evaluate")
    train = next(r for r in runs if r.data.tags.get("stage") == "train")
    assert ev.data.tags["train_run"] == train.info.run_id         # the links survive the replay
    assert "success_avg" in ev.data.metrics and "success_avg" in train.data.metrics
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "Unfinished runs" not in report and "| full |" in report, report[:3000]
    again = _tgm(tmp_path, "report", "--experiment", "tgm-tests", "--out", str(tmp_path / "rep2"))
    assert again.returncode == 0 and "logged onto" not in again.stderr   # a second report has nothing to sync


def test_a_refusal_names_a_holder_that_writes_its_record_just_after_taking_the_lock(tmp_path):
    """The holder writes who it is right after taking the lock; a run refused in between reads the record again
    instead of naming 'an unknown process'."""
    from tgm.core.lock import LockBusy, exclusive

    lock = tmp_path / "study.lock"
    code = ("import fcntl, json, os, sys, time\n"
            f"fd = os.open({str(lock)!r}, os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\nprint('locked', flush=True)\ntime.sleep(0.3)\n"
            "os.pwrite(fd, json.dumps({'pid': os.getpid(), 'host': 'h', 'started': 's', 'command': 'c'}).encode(), 0)\n"
            "time.sleep(10)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(LockBusy, match=f"pid {proc.pid} on h"):
            with exclusive(lock, "the work folder"):
                pass
    finally:
        proc.kill()
        proc.wait()
