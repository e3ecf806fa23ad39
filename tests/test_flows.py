"""The ablation DAG end to end with real Prefect (the module study on Prefect's temporary server in a temp home, as
nothing configured gives; the other commands on the worker's shared server, tests/cli_helpers.py) and a real SQLite
MLflow store: completes, logs every stage, is cached on rerun, retrains only a changed variant, resumes after a kill,
runs on a real local Dask cluster, and rejects bad parameters before any work starts."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_helpers import kill_group, run_tgm
from cli_helpers import tgm_env as _env

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parent.parent
# the tests preset (ablations/presets/tests.yaml) grown to a study that exercises every stage and branch: two
# variants (both replay strategies), both suites, the in-training checks and the physics checkers
SMOKE = ["--preset", "tests", "--variants", "full,baseline", "--set", "demos.episodes_per_task=3",
         "--set", "train.steps=12", "--set", "train.checkpoint_every=4", "--set", "train.warmup_steps=2",
         "--set", "eval.suites=[rlbench,colosseum]", "--set", "eval.max_actions=5", "--set", "replay.checkers=sim",
         "--set", "train.success_check_every=6", "--set", "train.success_check_episodes=1"]


def _tgm(home: Path, *args, timeout=900, check=True, ephemeral=False) -> dict:
    proc = run_tgm(["ablate", *args], _env(home, ephemeral), timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"tgm ablate failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}")
    out = proc.stdout
    return json.loads(out[out.index("{"):]) if "{" in out else {"returncode": proc.returncode, "stderr": proc.stderr}


def _runs(home: Path, experiment: str, parent: str) -> dict[str, object]:
    from mlflow import MlflowClient

    c = MlflowClient(tracking_uri=f"sqlite:///{home / '.tgm' / 'mlflow.db'}")
    exp = c.get_experiment_by_name(experiment)
    runs = c.search_runs([exp.experiment_id], f"tags.`mlflow.parentRunId` = '{parent}'", max_results=500)
    return {r.info.run_name: r for r in runs}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    home = tmp_path_factory.mktemp("tgm_home")
    first = _tgm(home, *SMOKE, ephemeral=True)   # the embedded defaults: Prefect's home and database in this home
    return home, first


def test_smoke_ablation_runs_every_stage_and_logs_it_to_mlflow(study):
    home, res = study
    assert res["failures"] == {}
    assert set(res["stages"].values()) == {"ran"}
    runs = _runs(home, res["experiment"], res["parent_run_id"])
    for name in ("demos", "replay/conventional", "replay/optimized", "train/full", "train/baseline",
                 "evaluate/full/rlbench/none", "evaluate/baseline/rlbench/none",
                 "evaluate/full/colosseum/distractor", "evaluate/baseline/colosseum/distractor"):
        assert name in runs, f"missing MLflow run {name}; have {sorted(runs)}"
        assert runs[name].info.status == "FINISHED"
    train = runs["train/full"]
    assert train.data.tags["variant"] == "full" and train.data.tags["mlflow.source.git.commit"]
    # each stage run's start and end are its stage's own (the manifest's interval), not when it was logged
    from tgm.core.io import read_manifest

    for name in ("train/full", "demos", "replay/optimized", "evaluate/full/rlbench/none"):
        run = runs[name]
        folder = home / ".tgm" / "work" / run.data.tags["stage"]
        start, end = read_manifest(next(folder.glob(f"*-{run.data.tags['content_key']}")))["stage_interval"]
        assert (run.info.start_time, run.info.end_time) == (int(start * 1000), int(end * 1000)), name
    assert train.data.tags["content_key"] != "[redacted]" and train.inputs.dataset_inputs   # lineage kept
    assert "loss" in train.data.metrics and "model.color_stream" in train.data.params
    assert any(k.startswith("train_success/") for k in train.data.metrics)    # the in-training check
    assert any(k.startswith("diagnosis/") for k in train.data.tags)           # and its Scenario A/B/C
    assert any(k.startswith("success/") and k.endswith("/repeat_0") for k in runs["evaluate/full/rlbench/none"].data.metrics)
    report = Path(res["report_dir"])
    for f in ("tables/table1_rlbench.md", "tables/table2_colosseum.tex", "tables/sampling_replay.csv"):
        assert (report / f).exists(), f
    assert "full" in (report / "tables/table1_rlbench.md").read_text()
    head = (report / "report.md").read_text()   # the run behind the tables, rebuilt from the study run
    assert "| command | `tgm ablate --preset tests --experiment tgm-tests --variants full,baseline --set " in head
    assert "| machine | " in head and "cores" in head
    assert "| wall time | at least " in head and "the study run was still open" in head   # compiled in the run


def test_rerun_with_same_inputs_is_fully_cached_also_on_the_dask_local_runner(study):
    """The rerun goes through the dask-local runner (a local Dask cluster): it completes the study, every stage
    cached, with the first run's figures. (The local runner's reuse: the changed-variant and sweep tests.)"""
    home, first = study
    again = _tgm(home, *SMOKE, "--runner", "dask-local")
    assert again["failures"] == {}
    assert set(again["stages"].values()) == {"cached"}, again["stages"]
    assert again["parent_run_id"] != first["parent_run_id"]
    assert again["success"] == first["success"]
    # the new parent run holds a complete set of child runs, so the report compiles from it alone
    runs = _runs(home, again["experiment"], again["parent_run_id"])
    assert "train/full" in runs
    # and its head says that its stages were reused, so its wall time is not the study's cost
    from tgm_reports import compile_report

    out = home / "rerun-report"
    compile_report(again["experiment"], out, tracking_uri=f"sqlite:///{home / '.tgm' / 'mlflow.db'}",
                   parent_run_id=again["parent_run_id"])
    reused = sum(r.data.tags.get("cached") == "true" for r in runs.values())
    # a reused stage's run says so, and carries the interval of the run that made it
    before = _runs(home, first["experiment"], first["parent_run_id"])["train/full"].info
    assert (runs["train/full"].info.start_time, runs["train/full"].info.end_time) == (before.start_time,
                                                                                      before.end_time)
    assert runs["train/full"].data.tags["mlflow.note.content"].startswith("Reused")
    head = (out / "report.md").read_text()
    assert reused and "| stages | " in head and f", {reused} of them reused from an earlier run" in head


def test_tgm_train_reuses_the_policy_the_ablation_trained(study):
    home, _ = study
    replay = next((home / ".tgm" / "work" / "replay").glob("optimized-*"))
    sets = [a for i, a in enumerate(SMOKE) if i and SMOKE[i - 1] == "--set"]
    proc = run_tgm(["train", "--variant", "full", "--preset", "tests", "--replay", str(replay),
                    *[x for s in sets for x in ("--set", s)]], _env(home), 300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout[proc.stdout.index("{"):])
    trained = list((home / ".tgm" / "work" / "train").glob("full-*"))
    assert [Path(out["out"])] == trained and out["steps"] == 12


def test_a_deleted_work_folder_is_recomputed_on_a_dask_cluster_with_the_local_runners_figures(study, tmp_path):
    """The work folder deleted while Prefect's storage remains: every stage is recomputed, here on a real cluster,
    as the paper preset uses one (``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1): every stage
    runs on the workers and gets the figures of the local runner. (One study for both behaviours: each needs a
    study whose every stage runs.)"""
    import shutil

    from distributed import Client

    from tgm.track.ui import free_port

    home, first = study
    shutil.rmtree(home / ".tgm" / "work")
    assert (home / ".tgm" / "prefect").exists()
    port, dask = free_port(), str(Path(sys.executable).with_name("dask"))
    env = {**_env(home), "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}   # a worker's stage may start processes
    log = open(tmp_path / "dask.log", "w")
    # each in its own process group, killed whole (the workers inherit the shared server's PREFECT_API_URL; on the
    # embedded defaults a worker's stages start Prefect servers that outlive it)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)]
    try:
        for i in range(2):
            procs.append(subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--host", "127.0.0.1",
                                           "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                           "--local-directory", str(tmp_path / f"worker{i}")],
                                          cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                          start_new_session=True))
        with Client(f"tcp://127.0.0.1:{port}", timeout=120) as client:
            client.wait_for_workers(2, timeout=120)
            res = _tgm(home, *SMOKE, "--runner", f"dask://127.0.0.1:{port}", "--experiment", "tgm-smoke-dask")
            ran_on = client.run(os.getpid)   # worker address -> pid
        assert set(res["stages"].values()) == {"ran"}, res["stages"]   # nothing reused: the outputs are gone
        assert res["failures"] == {} and res["success"] == first["success"]
        pids = {json.loads(m.read_text())["stage_pid"] for m in (home / ".tgm" / "work").glob("*/*/manifest.json")}
        assert pids and pids <= set(ran_on.values()), (pids, ran_on)   # every stage ran in a worker process
        runs = _runs(home, "tgm-smoke-dask", res["parent_run_id"])
        assert runs["train/full"].data.tags["content_key"] == _runs(home, first["experiment"],
                                                                    first["parent_run_id"])["train/full"].data.tags["content_key"]
    finally:
        for p in reversed(procs):
            kill_group(p)
        log.close()


def test_changing_one_variant_retrains_and_reevaluates_only_it(study):
    home, _ = study
    res = _tgm(home, *SMOKE, "--set-variant", "baseline:train.lr=0.0005")
    assert res["stages"]["train/baseline"] == "ran"
    assert res["stages"]["evaluate/baseline/rlbench"] == "ran"
    assert res["stages"]["train/full"] == "cached"
    assert res["stages"]["evaluate/full/rlbench"] == "cached"
    assert res["stages"]["demos"] == "cached" and res["stages"]["replay/optimized"] == "cached"


def test_killed_ablation_resumes_training_from_its_checkpoint(study):
    home, _ = study
    # full alone (a second --variants would add to the first, not replace it), no in-training checks, one suite:
    # what is killed and resumed is the training
    args = [*SMOKE, "--set", "train.steps=40", "--set", "train.checkpoint_every=5",
            "--set", "train.success_check_every=0", "--set", "eval.suites=[rlbench]"]
    args[args.index("full,baseline")] = "full"
    before = set((home / ".tgm" / "work" / "train").glob("full-*"))
    proc = subprocess.Popen([sys.executable, "-m", "tgm.cli", "ablate", *args], cwd=ROOT, env=_env(home),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 600
    ckpts = []
    while time.time() < deadline and not ckpts:
        ckpts = [p for d in set((home / ".tgm" / "work" / "train").glob("full-*")) - before
                 for p in d.glob("checkpoints/step_*.json") if json.loads(p.read_text())["step"] >= 5]
        time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert ckpts, "training never wrote a checkpoint"
    res = _tgm(home, *args)
    assert res["stages"]["demos"] == "cached" and res["stages"]["train/full"] == "ran"
    new_dirs = set((home / ".tgm" / "work" / "train").glob("full-*")) - before
    assert len(new_dirs) == 1
    manifest = json.loads((new_dirs.pop() / "manifest.json").read_text())
    assert manifest["steps"] == 40 and manifest["resumed_from_step"] >= 5


def test_sweep_runs_a_study_per_value_and_draws_the_scaling_curve(study, tmp_path):
    """``--sweep train.steps=12,16`` on the module study's recipe: the 12-step point reuses its full policy, the
    16-step point trains; each point is a study run with its sweep tags, and the scaling table's cells are the
    points' own evaluations; ``tgm report --sweep`` regenerates the same files from MLflow."""
    import csv

    from mlflow import MlflowClient

    home, _ = study
    args = _without(SMOKE, "train.steps=12")
    args[args.index("full,baseline")] = "full"
    res = _tgm(home, *args, "--sweep", "train.steps=12,16")
    assert res["failures"] == {} and res["experiment"] == "tgm-tests-sweep" and list(res["points"]) == ["12", "16"]
    assert res["points"]["12"]["stages"]["train/full"] == "cached" and res["points"]["16"]["stages"]["train/full"] == "ran"
    client = MlflowClient(tracking_uri=f"sqlite:///{home / '.tgm' / 'mlflow.db'}")
    success = {}
    for value, point in res["points"].items():
        tags = client.get_run(point["parent_run_id"]).data.tags
        assert (tags["sweep.key"], tags["sweep.value"], float(tags["sweep.x"])) == ("train.steps", value, 8 * int(value))
        runs = _runs(home, "tgm-tests-sweep", point["parent_run_id"])
        success[8 * int(value)] = runs["evaluate/full/rlbench/none"].data.metrics["success_avg"]
    out = Path(res["scaling_dir"])
    rows = list(csv.DictReader((out / "tables" / "scaling.csv").open()))
    avg = {float(r["mean"]): r for r in rows if r["row"].endswith("· average") and r["column"] == "x"}
    assert sorted(avg) == sorted(success)
    means = {float(r["row"].split("=")[1].split(" ")[0]) * 8: float(r["mean"]) for r in rows
             if r["row"].endswith("· average") and r["column"] == "success %"}
    assert means == pytest.approx(success)
    assert (out / "figures" / "scaling.png").stat().st_size > 10_000
    again = tmp_path / "again"
    proc = run_tgm(["report", "--experiment", "tgm-tests-sweep", "--sweep", "train.steps", "--out", str(again)],
                   _env(home), 300)
    assert proc.returncode == 0, proc.stderr
    for f in ("scaling.md", "tables/scaling.csv", "figures/scaling.png"):
        assert (again / f).read_bytes() == (out / f).read_bytes(), f


def _without(args: list[str], value: str) -> list[str]:
    """``args`` without the ``--set value`` pair."""
    i = args.index(value)
    return args[:i - 1] + args[i + 1:]


def test_bad_parameters_fail_before_any_work(tmp_path):
    for args, msg in ((["--variants", "fulll"], "unknown variant"), (["--preset", "quik"], "'quik' is not one of"),
                      (["--tasks", "stack_blokcs"], "unknown task"), (["--set", "train.stepz=3"], "stepz"),
                      (["--sweep", "train.steps=4"], "two values or more"),
                      (["--sweep", "replay.clean=0,1"], "not a number of the config")):
        proc = run_tgm(["ablate", *args], _env(tmp_path), 120)
        assert proc.returncode == 2, proc.stderr
        assert msg in proc.stderr
    assert not (tmp_path / ".tgm" / "work").exists()
