"""reports/: a small study written by the REAL stage writers (``tgm.track.stages.log_*``, called as the ablation
flow calls them) into a temporary SQLite MLflow store, read back by ``load_study`` and compiled into tables.

The stage outputs are built in this file with the shapes the stages write (manifests of ``generate_demos``,
``build_replay``, ``train_policy``; the evaluator's ``episodes.jsonl`` records), since running even the smallest
real stages takes minutes. All numbers are made-up test data; the round-trip test checks that every cell
``load_study`` returns equals what those outputs say.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import tempfile
from pathlib import Path

import pytest
from mlflow_helpers import fresh_store, template_db
from scipy.stats import ttest_1samp
from statsmodels.stats.contingency_tables import mcnemar
from statsmodels.stats.multitest import multipletests
from statsmodels.stats.proportion import proportion_confint

from tgm.evaluate.stats import (
    INCONCLUSIVE,
    REPRODUCED,
    claim_verdict,
    paired_comparison,
    success_interval,
)
from tgm_reports import compile_report, load_study
from tgm_reports.tables import (
    MEASURED_LABEL,
    MISSING,
    PUBLISHED_LABEL,
    table1_rlbench,
    to_markdown,
)
from tgm.track import Tracker
from tgm.track import contract as c
from tgm.track.stages import log_demos, log_evaluate, log_replay, log_train

pytestmark = pytest.mark.integration
EXP = "writer-study"
TASKS = ("close_jar", "setup_chess", "stack_cups")
EPISODES, REPEATS, STEPS = 10, 3, 90
# per-variant evaluation level (percent, a multiple of 100 / EPISODES) and final training success (percent);
# wo_itm fails while its training run is logged and has no results at all
EVAL_LEVEL = {"full": 70, "wo_ctm": 60, "wo_cib": 40, "depth_branch": 50, "baseline": 30, "wo_motion_saliency": 60}
TRAIN_LEVEL = {"full": 80, "wo_ctm": 70, "wo_cib": 60, "depth_branch": 65, "baseline": 50, "wo_motion_saliency": 72}
COLOSSEUM = {"mo_color": -10, "all_factors": -20}   # setting -> level offset (quick's suite has no "none")
REPLAYS = {"conventional": dict(bytes=40_000_000, keyframe=900, demo_aug=300, clean=False,
                                layouts={"per_camera_images": 20_000_000, "compact": 1_500_000}),
           "optimized": dict(bytes=6_000_000, keyframe=150, demo_aug=300, clean=True,
                             layouts={"per_camera_images": 5_000_000, "compact": 400_000})}


def rate(level: int, task_i: int, repeat: int) -> int:
    """The planned success (percent) of one (task, repeat) cell."""
    return max(0, min(100, level + 10 * task_i + 10 * (repeat - 1)))


# ----------------------------------------------------------------------------------- stage outputs
def demos_manifest() -> dict:
    return {"stage": "demos", "tasks": list(TASKS), "episodes_per_task": 4, "seed": 0, "perturbation": None,
            "image_size": 64, "episodes": dict.fromkeys(TASKS, 4),
            "failed_discarded": {t: i for i, t in enumerate(TASKS)},
            "new_episodes": 12, "new_failures": 3, "bytes": 1_234_567, "wall_time_s": 12.5,
            "content_hash": "demoshash", "config_hash": "cfg", "balance_variations": True,
            "variations": {t: {"0": 2, "1": 2} for t in TASKS},
            "heuristic_keyframe_agreement": {"precision": 0.9, "recall": 0.8}, "incomplete": {},
            "flow_key": "dk", "stage_interval": [0.0, 1.0]}


def replay_manifest(strategy: str) -> dict:
    from tgm.config import ReplayConfig

    r = REPLAYS[strategy]
    kf, da = r["keyframe"], r["demo_aug"]
    hist = [(kf // 5) * (1 + (strategy == "conventional") * k) for k in range(5)]
    remedies = {}
    if r["clean"]:   # build_replay reports every remedy only when cleaning is on
        remedies = {rem: {"status": {"applied": 4}, "num_changed": n, "episodes_changed": min(n, 4), "per_episode": {}}
                    for rem, n in (("motion_saliency", 12), ("ik_retreat", 3), ("via_points", 0),
                                   ("curvature_peaks", 0), ("clearance_offset", 5))}
    return {"stage": "replay", "format_version": 3, "strategy": strategy,
            "config": ReplayConfig(strategy=strategy, clean=r["clean"]).model_dump(mode="json"),
            "inputs": {"demos_dir": "/demos", "demos_hash": "demoshash", "episodes": 12, "checkers": None},
            "content_hash": f"replay-{strategy}", "output_hash": "x", "bytes_on_disk": r["bytes"],
            "bytes_observations": r["bytes"] // 2, "num_samples": kf + da, "num_observations": 400,
            "num_unique_pairs": kf + da, "counts_per_kind": {"keyframe": kf, "demo_aug": da},
            "counts_per_task": {t: (kf + da) // 3 for t in TASKS}, "temporal_histogram": hist,
            "build_seconds": 3.25, "cleaning": {"enabled": r["clean"], "remedies": remedies, "modified_plans": {}},
            "storage": {"observation_layout": "per_camera_images" if strategy == "conventional" else "compact",
                        "observation_data_bytes_by_layout": r["layouts"]},
            "files": [], "flow_key": f"rk-{strategy}", "stage_interval": [1.0, 2.0]}


def train_manifest(variant: str) -> dict:
    level = TRAIN_LEVEL.get(variant, 0)
    history = [{"step": s, "lr": 1e-3, "loss": round(2.0 / (1 + s), 5), "loss_heatmap1": 1.0,
                "stage1_error_m": 0.05, "rotation_acc": 0.5} for s in range(0, STEPS, 10)]
    # validation-seed success: half the training seeds' (the sampling table reads it)
    curve = [{"step": s, "success": {"tasks": {t: level / 100 * s / STEPS for t in TASKS},
                                     "variations": {t: {"0": level / 100 * s / STEPS} for t in TASKS},
                                     "val": {"tasks": {t: level / 200 * s / STEPS for t in TASKS}}}}
             for s in range(10, STEPS + 1, 10)]
    history += curve
    return {"stage": "train", "variant": variant, "preset": "smoke", "key": f"tk-{variant}", "complete": True,
            "steps": STEPS, "resumed_from_step": 0, "policy": f"/nonexistent/{variant}/policy", "replay": "/replay",
            "replay_content_hash": "rh", "replay_strategy": "conventional" if variant == "baseline" else "optimized",
            "num_samples": 450, "wall_time_s": 180.0 if variant == "baseline" else 90.0, "samples_per_s": 40.0,
            "final_metrics": {"loss": 0.1}, "history": history, "success_curve": curve,
            "diagnosis": {t: {"task": t, "scenario": "healthy", "remedy": "none", "evidence": {}} for t in TASKS},
            "device": "cpu", "parameters": 812_345, "flow_key": f"tk-{variant}", "stage_interval": [2.0, 3.0]}


def episode_records(variant: str, suite: str, setting: str, split: str, level: int) -> list[dict]:
    """The evaluator's records (``run_episode`` with ``_run_spec``'s meta): the first ``rate / 10`` of each
    (task, repeat)'s EPISODES episodes succeed."""
    recs = []
    for i, task in enumerate(TASKS):
        for r in range(REPEATS):
            wins = rate(level, i, r) * EPISODES // 100
            for e in range(EPISODES):
                ok = e < wins
                recs.append({"suite": suite, "task": task, "setting": setting, "repeat": r, "episode": e,
                             "seed": 1000 * r + e, "split": split, "worker_pid": 1, "variation": e % 2,
                             "perturbation": None if setting == "none" else setting, "instruction": f"do {task}",
                             "success": ok, "n_actions": 5, "failure_cause": None if ok else "timeout",
                             "wall_time_s": 0.5, "cpu_time_s": 0.4, "rendered": False,
                             "events": {"ik_failures": 0, "dropped": [], "wrong_object": [], "table_contacts": 0,
                                        "object_contacts": 0}, "perturbation_log": {}, "attempts": 1})
    return recs


def write_eval_dir(root: Path, name: str, records: list[dict]) -> Path:
    from tgm.evaluate.stats import summarize

    d = root / name
    d.mkdir(parents=True, exist_ok=True)
    (d / "episodes.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
    (d / "summary.json").write_text(json.dumps(summarize(records)))
    return d


class FailingTracker(Tracker):
    """A tracker whose artifact upload fails: the writer's run ends FAILED after its metrics were logged."""

    def log_dict(self, run_id, obj, artifact_file):
        raise RuntimeError("artifact store unavailable")


# ----------------------------------------------------------------------------------- the study
def evaluation_dirs() -> list[tuple[str, str, str, dict[str, int]]]:
    """(variant, suite, split, {setting: level}) of every evaluation folder the flow would log for this study."""
    out = []
    for variant, level in EVAL_LEVEL.items():
        out.append((variant, "rlbench", "test", {"none": level}))
        if variant in ("full", "wo_cib", "depth_branch"):
            out.append((variant, "rlbench", "train", {"none": level + 20}))
        if variant in ("full", "wo_ctm", "baseline"):
            out.append((variant, "colosseum", "test", {s: level + d for s, d in COLOSSEUM.items()}))
    return out


def planned_evaluations() -> list[tuple[str, str, str, str, int]]:
    """(variant, suite, setting, split, level): one per evaluate run."""
    return [(v, suite, setting, split, level) for v, suite, split, levels in evaluation_dirs()
            for setting, level in levels.items()]


def build_study(uri: str, work: Path) -> tuple[str, str]:
    """An older study, then this one: demos, both replays, every variant's training (wo_itm's writer fails),
    every planned evaluation (full's RLBench one after a failed first attempt with wrong numbers)."""
    from tgm.config import load_config

    t = Tracker(uri, EXP)
    old = t.start_parent(c.study_run_name("older"))     # an earlier study that the default must not pick
    t.end(old)
    parent = t.start_parent(c.study_run_name("smoke"),   # the parameters and tags the flow gives a study run
                            params={"preset": "smoke", "variants": list(EVAL_LEVEL), "tasks": list(TASKS),
                                    "train_seeds": [0], "overrides": ["eval.episodes=5"],
                                    "variant_overrides": {"wo_cib": ["model.cib_fusion=sum"]}},
                            tags={"preset": "smoke", "machine": "Test CPU, 2 cores, 24.0 GiB"})
    dm = demos_manifest()
    log_demos(t, parent, dm, "dk", "flow-1", cached=False)
    for strategy in REPLAYS:
        log_replay(t, parent, replay_manifest(strategy), f"rk-{strategy}", dm["content_hash"], "flow-1")
    train_runs = {}
    cfg = load_config("smoke", "full").model_dump(mode="json")
    for variant in EVAL_LEVEL:
        train_runs[variant] = log_train(t, parent, train_manifest(variant), cfg, f"tk-{variant}", "rk", "flow-1",
                                        register=False)
    failing = FailingTracker(uri, EXP)
    with pytest.raises(RuntimeError):
        log_train(failing, parent, train_manifest("wo_itm"), cfg, "tk-wo_itm", "rk", "flow-1", register=False)
    bad = write_eval_dir(work, "full-rlbench-bad", episode_records("full", "rlbench", "none", "test", -100))
    with pytest.raises(RuntimeError):
        log_evaluate(failing, parent, bad, "full", "rlbench", "ek", train_runs["full"], "flow-1")
    for variant, suite, split, levels in evaluation_dirs():   # one folder per suite, all its settings
        recs = [r for setting, level in levels.items() for r in episode_records(variant, suite, setting, split, level)]
        edir = write_eval_dir(work, f"{variant}-{suite}-{split}", recs)
        res = log_evaluate(t, parent, edir, variant, suite, "ek", train_runs[variant], "flow-1", split=split)
        if (suite, split) == ("rlbench", "test"):
            t.log_metrics(train_runs[variant], {c.SUCCESS_AVG: res["success_avg"]})
    t.end(parent)
    return parent, old


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    base = tmp_path_factory.mktemp("reports")
    uri = fresh_store(template_db(tmp_path_factory), base / "store")
    parent, old = build_study(uri, base / "work")
    return uri, parent, old, base


@pytest.fixture(scope="module")
def default_report(study):
    """The default report (``compile_report`` of the latest study run), compiled once: the tests that only read its
    files share it (none writes into it)."""
    uri, _, _, base = study
    out = base / "report"
    return out, compile_report(EXP, out, tracking_uri=uri)


def _digest(d):
    return {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


# ----------------------------------------------------------------------------------- round trip
def test_round_trip_every_cell(study):
    """What the writers logged is what the reader returns: every evaluation cell (per task, repeat, setting,
    split), every training curve, every replay figure, the variants and the unfinished runs."""
    uri, parent, _, _ = study
    s = load_study(EXP, uri)
    assert s.parent_id == parent and s.parent_name == "ablation/smoke"
    assert sorted(s.variants) == sorted([*EVAL_LEVEL, "wo_itm"])
    assert s.failed == ["train/wo_itm"]          # full's failed evaluation was retried: not listed

    planned = planned_evaluations()
    got = {(e.variant, e.suite, e.setting, e.split): e for e in s.evals}
    assert set(got) == {p[:4] for p in planned}
    for variant, suite, setting, split, level in planned:
        e = got[(variant, suite, setting, split)]
        assert e.run_name == c.evaluate_run_name(variant, suite, setting, split)
        assert sorted(e.tasks) == list(TASKS)
        for i, task in enumerate(TASKS):
            cell = e.tasks[task]
            assert cell.repeats == tuple(float(rate(level, i, r)) for r in range(REPEATS)), (e.run_name, task)
            assert cell.n == REPEATS and cell.mean == pytest.approx(sum(cell.repeats) / REPEATS)

    assert set(s.trains) == set(EVAL_LEVEL)
    assert {tr.train_seed for tr in s.trains.values()} == {0} and s.warnings == []
    for variant in EVAL_LEVEL:
        assert s.trains[variant].diagnosis == dict.fromkeys(TASKS, "healthy")
        tm, tr = train_manifest(variant), s.trains[variant]
        assert tr.hardware == "1xCPU core" and tr.strategy == tm["replay_strategy"]
        assert tr.wall_time_s == tm["wall_time_s"]
        assert tr.loss == [(h["step"], h["loss"]) for h in tm["history"] if "loss" in h]
        curve = tm["success_curve"]
        assert tr.elapsed == [(h["step"], pytest.approx(tm["wall_time_s"] * h["step"] / STEPS)) for h in curve]
        assert sorted(tr.train_success) == list(TASKS)
        for task in TASKS:
            assert tr.train_success[task] == [(h["step"], pytest.approx(100 * h["success"]["tasks"][task]))
                                              for h in curve]

    assert set(s.replays) == set(REPLAYS)
    for strategy, rr in s.replays.items():
        m = replay_manifest(strategy)
        expected = {c.BYTES: m["bytes_on_disk"], c.SAMPLES: m["num_samples"], "build_seconds": m["build_seconds"],
                    **{c.samples_metric(k): n for k, n in m["counts_per_kind"].items()},
                    **{c.cleaning_metric(r): v["num_changed"] for r, v in m["cleaning"]["remedies"].items()},
                    **{c.cleaning_metric(r, k): v[k] for r, v in m["cleaning"]["remedies"].items()
                       for k in ("episodes_changed", "check_seconds") if k in v}}
        assert rr.metrics == expected
        assert rr.temporal_histogram == {str(i): float(v) for i, v in enumerate(m["temporal_histogram"])}


def _records_in_mlflow(t: Tracker, run) -> list[dict]:
    """The episode records an evaluate run holds (its ``episodes.json``), downloaded straight from MLflow."""
    with tempfile.TemporaryDirectory() as d:
        return json.loads(Path(t.client.download_artifacts(run.info.run_id, c.EPISODES_ARTIFACT, d)).read_text())


def test_cell_intervals_against_the_records_in_mlflow(study):
    """Every cell's interval and episode count, computed directly from the episode records in MLflow (statsmodels'
    Wilson interval of its successes); the compact outcomes artifact says what the records say."""
    uri, parent, _, _ = study
    s = load_study(EXP, uri)
    t = Tracker(uri, EXP)
    runs = {r.info.run_name: r for r in t.find_runs(parent_id=parent) if r.info.status == "FINISHED"}
    for variant, suite, setting, split, _ in planned_evaluations():
        run = runs[c.evaluate_run_name(variant, suite, setting, split)]
        recs = _records_in_mlflow(t, run)
        with tempfile.TemporaryDirectory() as d:
            compact = json.loads(Path(t.client.download_artifacts(run.info.run_id, c.OUTCOMES_ARTIFACT, d)).read_text())
        assert c.parse_outcomes(compact) == c.parse_outcomes(recs)
        e = s.eval(variant, suite, setting, split)
        for task in TASKS:
            mine = [r for r in recs if r["task"] == task]
            k, n = sum(r["success"] for r in mine), len(mine)
            lo, hi = proportion_confint(k, n, alpha=0.05, method="wilson")
            cell = e.tasks[task]
            assert cell.episodes == n == EPISODES * REPEATS
            assert cell.ci == pytest.approx((100 * lo, 100 * hi)), (run.info.run_name, task)
        avg = e.average()
        k = sum(r["success"] for r in recs)
        assert avg.ci == pytest.approx(tuple(100 * x for x in proportion_confint(k, len(recs), method="wilson")))


def test_paired_table_against_the_records_in_mlflow(study, default_report):
    """paired_vs_full: each variant's pairs with full on shared (task, setting, seed), the difference, its
    interval, the exact McNemar p (statsmodels, on the table of the records; one training seed), its Holm
    adjustment over the table (statsmodels) and the verdict."""
    uri, parent, _, _ = study
    out, _ = default_report
    rows = list(csv.DictReader(io.StringIO((out / "tables/paired_vs_full.csv").read_text())))
    t = Tracker(uri, EXP)
    runs = {r.info.run_name: r for r in t.find_runs(parent_id=parent) if r.info.status == "FINISHED"}
    full = {(r["task"], r["setting"], r["seed"]): r["success"]
            for r in _records_in_mlflow(t, runs[c.evaluate_run_name("full", "rlbench", "none")])}
    for variant in ("wo_ctm", "wo_cib", "depth_branch", "baseline", "wo_motion_saliency"):
        var = {(r["task"], r["setting"], r["seed"]): r["success"]
               for r in _records_in_mlflow(t, runs[c.evaluate_run_name(variant, "rlbench", "none")])}
        keys = sorted(set(full) & set(var))
        x, y = [int(full[k]) for k in keys], [int(var[k]) for k in keys]
        n10 = sum(a and not b for a, b in zip(x, y))
        n01 = sum(b and not a for a, b in zip(x, y))
        n11 = sum(a and b for a, b in zip(x, y))
        p = mcnemar([[n11, n10], [n01, len(keys) - n11 - n10 - n01]], exact=True).pvalue
        direct = paired_comparison([(x, y)])
        got = {r["column"]: r for r in rows if r["row"] == variant and r["source"].startswith("rlbench")}
        assert int(got["Pairs"]["text"]) == len(keys) == EPISODES * REPEATS * len(TASKS)
        d = got["Δ (variant - full) [95% CI]"]
        assert float(d["mean"]) == pytest.approx(100 * (sum(y) - sum(x)) / len(keys), abs=1e-4)
        assert (float(d["ci_low"]), float(d["ci_high"])) == pytest.approx(direct["ci"], abs=1e-4)
        assert float(got["p"]["mean"]) == pytest.approx(p, rel=1e-5)
        assert got["Verdict (Holm)"]["text"] == REPRODUCED       # full is ahead on every (task, repeat)
        assert float(d["ci_high"]) < 0
    ps = [r for r in rows if r["column"] == "p" and r["mean"]]
    holm = multipletests([float(r["mean"]) for r in ps], method="holm")[1]
    got = {(r["source"], r["row"]): float(r["mean"]) for r in rows if r["column"] == "Holm p" and r["mean"]}
    assert [got[(r["source"], r["row"])] for r in ps] == pytest.approx(list(holm), rel=1e-5)
    md = (out / "tables/paired_vs_full.md").read_text()
    assert "**rlbench / RLBench (none)**" in md and "**colosseum / MO-COLOR (mo_color)**" in md
    assert f"| wo_itm | full > wo_itm | {MISSING} |" in md           # failed: listed as missing
    colosseum = md.split("**colosseum / MO-COLOR (mo_color)**")[1]
    assert "| wo_cib |" not in colosseum                             # evaluated, just not on COLOSSEUM
    tex = (out / "tables/paired_vs_full.tex").read_text()
    assert r"\label{tab:paired_vs_full}" in tex and r"full $>$ wo\_ctm" in tex and r"$<$0.001" in tex
    diag = (out / "tables/diagnosis.md").read_text()
    assert "| full | healthy | healthy | healthy |" in diag and f"| wo_itm | {MISSING} |" in diag
    assert "### Training diagnosis per task" in (out / "report.md").read_text()


def test_error_bars_are_the_interval_within_0_100():
    from tgm_reports.plots import error_bar
    from tgm_reports.study import Cell

    assert error_bar(Cell(62.5, 17.7, ci=(40.1, 80.2))) == (40.1, 80.2)
    assert error_bar(Cell(95.0, 10.0)) == (85.0, 100.0)                 # no interval: mean ± std, clipped
    assert error_bar(Cell(5.0, 10.0)) == (0.0, 15.0)
    assert error_bar(Cell(0.0, 0.0, ci=(0.0, 32.4))) == (0.0, 32.4)
    assert error_bar(None) == (0.0, 0.0) and error_bar(Cell(50.0)) == (50.0, 50.0)


def test_writers_log_the_contracts_names(study):
    """Run names and tags of the writers' runs, and the metrics the reader does not parse."""
    uri, parent, _, _ = study
    t = Tracker(uri, EXP)
    runs = {r.info.run_name: r for r in t.find_runs(parent_id=parent) if r.info.status == "FINISHED"}
    assert {c.demos_run_name(), c.replay_run_name("optimized"), c.train_run_name("full"),
            c.evaluate_run_name("full", "rlbench", "none", "train"),
            c.evaluate_run_name("full", "colosseum", "mo_color")} <= set(runs)
    demos = runs[c.demos_run_name()].data
    dm = demos_manifest()
    assert demos.metrics[c.episodes_metric("close_jar")] == 4 and demos.metrics[c.BYTES] == dm["bytes"]
    assert demos.metrics[c.failed_discarded_metric("stack_cups")] == 2
    assert demos.metrics[c.keyframe_agreement_metric("recall")] == pytest.approx(0.8)
    full = runs[c.train_run_name("full")].data
    assert full.tags["stage"] == "train" and full.tags["variant"] == "full" and full.tags["cached"] == "false"
    assert full.tags[c.diagnosis_tag("setup_chess")] == "healthy" and full.metrics[c.SUCCESS_AVG] == 80.0
    ev = runs[c.evaluate_run_name("full", "rlbench", "none", "train")].data
    assert (ev.tags["suite"], ev.tags["setting"], ev.tags["split"]) == ("rlbench", "none", "train")
    assert ev.metrics[c.success_metric("close_jar", 2)] == 100.0


# ----------------------------------------------------------------------------------- tables
def test_compile_and_regenerate_identically(study, default_report):
    uri, parent, _, base = study
    first_out, written = default_report
    assert {"tables/table1_rlbench.md", "tables/table1_rlbench.tex", "tables/table1_rlbench.csv",
            "tables/table2_colosseum.md", "tables/table3_color_inversion.tex", "tables/sampling_replay.md",
            "tables/sampling_training.csv", "tables/cleaning_remedies.md", "figures/training_curves.png",
            "figures/rlbench_tasks.png", "figures/colosseum_settings.png", "figures/replay_size.png",
            "figures/temporal_histogram.png", "report.md"} <= set(written)
    first = _digest(first_out)
    out = base / "out"         # a second compile, of the study run named, in another folder: the same bytes
    compile_report(EXP, out, tracking_uri=uri, parent_run_id=parent)
    assert _digest(out) == first
    for png in out.glob("figures/*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and b"Software" not in png.read_bytes()


def test_table1_contents(default_report):
    out, _ = default_report
    md = (out / "tables/table1_rlbench.md").read_text()
    for v in ("full", "wo_ctm", "wo_cib", "depth_branch", "baseline", "wo_itm"):
        assert f"| {v} |" in md
    assert PUBLISHED_LABEL in md and "| BridgeVLA |" in md and "| TGM-VLA |" in md
    # full is best on every task in our block: its mean ± std (repeats 10 points apart: std 10.0) is bold
    full_row = next(line for line in md.splitlines() if line.startswith("| full |"))
    assert "**80.0 ± 10.0 [" in full_row and "**70.0 ± 10.0 [" in full_row and "1xCPU core" in full_row
    # close_jar: 21 of 30 episodes: the Wilson interval beside mean ± std
    lo, hi = proportion_confint(21, 30, method="wilson")
    assert f"**70.0 ± 10.0 [{100 * lo:.1f}, {100 * hi:.1f}]**" in full_row
    wo_itm = next(line for line in md.splitlines() if line.startswith("| wo_itm |"))
    assert wo_itm.count(MISSING) >= 4 and "**" not in wo_itm
    # the failed evaluate attempt (0 %) was superseded by the finished retry
    assert "| 0.0" not in full_row
    report = (out / "report.md").read_text()
    assert "`train/wo_itm`" in report and "`evaluate/full/rlbench/none`" not in report
    tex = (out / "tables/table1_rlbench.tex").read_text()
    assert all(r in tex for r in (r"\toprule", r"\midrule", r"\bottomrule"))
    assert r"\textbf{80.0 $\pm$ 10.0 [" in tex and r"\textit{published (RLBench/CoppeliaSim)}" in tex
    rows = list(csv.DictReader(io.StringIO((out / "tables/table1_rlbench.csv").read_text())))
    pub = [r for r in rows if r["source"] == PUBLISHED_LABEL and r["row"] == "TGM-VLA" and r["column"] == "stack_cups"]
    assert pub and pub[0]["mean"] == "87.0000"
    miss = [r for r in rows if r["row"] == "wo_itm" and r["column"] == "close_jar"]
    assert miss[0]["text"] == MISSING and miss[0]["mean"] == "" and miss[0]["ci_low"] == ""
    cj = next(r for r in rows if (r["source"], r["row"], r["column"]) == (MEASURED_LABEL, "full", "close_jar"))
    assert (float(cj["mean"]), float(cj["std"]), int(cj["n_episodes"]), int(cj["n"])) == (70.0, 10.0, 30, REPEATS)
    assert (float(cj["ci_low"]), float(cj["ci_high"])) == pytest.approx((100 * lo, 100 * hi), abs=1e-4)


def test_paired_pools_settings_per_training_seed():
    from tgm_reports.study import EvalResult, Outcome, Study

    def ev(variant, setting, wins):     # two training seeds, two evaluation seeds each
        outs = tuple(Outcome(ts, "close_jar", setting, 0, i, 100 + i, bool(w))
                     for ts, ws in enumerate(wins) for i, w in enumerate(ws))
        return EvalResult(variant, "colosseum", setting, "test", {}, train_seeds=(0, 1), outcomes=outs)

    s = Study("x", "p", "p", ["full", "wo_cib"], evals=[
        ev("full", "distractor", [[1, 1], [0, 1]]), ev("wo_cib", "distractor", [[0, 1], [0, 0]]),
        ev("full", "all_factors", [[1, 0], [1, 1]]), ev("wo_cib", "all_factors", [[1, 1], [0, 1]])])
    # per training seed: distractor's episodes, then all_factors'
    assert s.paired("wo_cib", "colosseum", ("distractor", "all_factors")) == [
        ([1, 1, 1, 0], [0, 1, 1, 1]), ([0, 1, 1, 1], [0, 0, 0, 1])]
    assert s.paired("wo_cib", "colosseum", "distractor") == [([1, 1], [0, 1]), ([0, 1], [0, 0])]
    assert s.paired("wo_cib", "colosseum", ("distractor", "mo_size")) == s.paired("wo_cib", "colosseum", "distractor")


def _published_mean(name: str, key: str, model_key: str, model: str, keys) -> float:
    from tgm_reports.reference import read_reference

    vals = [float(r["success_mean"]) for r in read_reference(name) if r[model_key] == model and r[key] in keys]
    assert len(vals) == len(keys)
    return sum(vals) / len(vals)


def test_claims_table(study, default_report):
    """One row per claim, its figures computed from the episode records the store holds; the paper's figures on
    the tasks and settings we measured (from the reference CSVs); Holm over the table's family."""
    from tgm.sim.colors import DARK_TASKS

    uri, _, _, _ = study
    out, _ = default_report
    lines = (out / "tables/claims.md").read_text().splitlines()
    rows = list(csv.DictReader(io.StringIO((out / "tables/claims.csv").read_text())))
    s = load_study(EXP, uri)
    r = paired_comparison(s.paired("wo_cib", "rlbench"))
    row = next(ln for ln in lines if ln.startswith("| Table I: full > wo_cib (every task) |"))
    assert f"| {0.0 - r['diff']:.1f} [{0.0 - r['ci'][1]:.1f}, {0.0 - r['ci'][0]:.1f}] |" in row
    assert f"| 1 × {r['n']} |" in row
    # Table I: the paper's TGM-VLA vs w/o CTM on close_jar and stack_cups (setup_chess is not in its Table I)
    a = _published_mean("rlbench_published.csv", "task", "model", "TGM-VLA", ("close_jar", "stack_cups"))
    b = _published_mean("rlbench_published.csv", "task", "model", "TGM-VLA w/o CTM", ("close_jar", "stack_cups"))
    ctm = next(ln for ln in lines if ln.startswith("| Table I: full > wo_ctm"))
    assert f"{a:.1f} vs {b:.1f} ({a - b:+.1f}; Table I, TGM-VLA w/o CTM, mean of close_jar, stack_cups)" in ctm
    notes = "\n".join(lines)
    assert "Table I: setup_chess" in notes        # where ours pools more than the paper published
    r = paired_comparison(s.paired("wo_ctm", "rlbench"))   # the one-sided bound against the paper's Δ
    from scipy.stats import t as student_t

    upper = -(r["diff"] - student_t.ppf(0.95, r["df"]) * r["se"])
    said = "excluded" if upper < a - b else "not excluded"
    assert f"an effect as large as the paper's ({a - b:+.1f}) is {said} at 95% (upper bound {upper:+.1f})" in ctm
    assert "one training seed: the seed variance is unknown" in ctm
    # Table III: the dark-object tasks only; the paper's mean of its two tasks
    t3 = next(ln for ln in lines if ln.startswith("| Table III: full > wo_cib (test seeds; stack_cups, setup_chess)"))
    n = sum(len(x) for x, _ in s.paired("wo_cib", "rlbench", tasks=set(DARK_TASKS)))     # no meat_off_grill here
    assert f"| 1 × {n} |" in t3 and "58.5 vs 43.0 (+15.5;" in t3
    # Table II: the paper's figures on the two settings measured, not its 14-setting average
    t2 = next(ln for ln in lines if ln.startswith("| Table II: full > baseline"))
    a2 = _published_mean("colosseum_published.csv", "setting", "model", "TGM-VLA", ("All Perturbations", "MO-COLOR"))
    b2 = _published_mean("colosseum_published.csv", "setting", "model", "RVT-2", ("All Perturbations", "MO-COLOR"))
    assert f"{a2:.1f} vs {b2:.1f} ({a2 - b2:+.1f}; Table II, RVT-2, mean of All Perturbations, MO-COLOR)" in t2
    pooled = s.paired("wo_cib", "colosseum", ("all_factors", "mo_color"))
    t2 = next(ln for ln in lines if ln.startswith("| Table II: full > wo_cib"))
    n2 = sum(len(x) for x, _ in pooled)       # pooled over the settings per training seed ("—" without outcomes)
    assert (f"| 1 × {n2} |" if n2 else "| — | — | — |") in t2
    rem = next(ln for ln in lines if ln.startswith("| Sec. III-A: motion_saliency helps"))
    assert "60% → 100%" in rem
    # the family: Holm (statsmodels) over every row's p; each verdict from its Holm p and interval
    ps = [x for x in rows if x["column"] == "p" and x["mean"]]
    holm = dict(zip((x["row"] for x in ps), multipletests([float(x["mean"]) for x in ps], method="holm")[1]))
    by = {(x["row"], x["column"]): x for x in rows}
    for label, h in holm.items():
        assert float(by[(label, "Holm p")]["mean"]) == pytest.approx(h, rel=1e-5)
        d = by[(label, "Δ full − variant [95% CI]")]
        assert by[(label, "Verdict (Holm)")]["text"] == claim_verdict((float(d["ci_low"]), float(d["ci_high"])), h)
    assert f"Family: the {len(ps)} claims of this table with a test" in notes
    tex = (out / "tables/claims.tex").read_text()
    assert r"1 $\times$ " in tex and "×" not in tex and "≥" not in tex
    report = (out / "report.md").read_text()
    assert report.index("The paper's claims on our suite") < report.index("Table I: multi-task success")


def test_remedy_pairs_from_a_second_study_get_their_own_section(study, default_report):
    uri, _, _, base = study
    out = base / "with-remedies"
    written = compile_report(EXP, out, tracking_uri=uri, remedies_experiment=EXP)
    assert {"tables/remedy_claims.md", "tables/remedy_cleaning.csv"} <= set(written)
    rows = [ln for ln in (out / "tables/remedy_claims.md").read_text().splitlines() if ln.startswith("| ")][1:]
    assert rows and all(r.startswith("| Sec. III-A: ") for r in rows)          # the remedy rows alone
    report = (out / "report.md").read_text()
    head = report.index(f"## Sec. III-A: the remedy pairs (experiment {EXP})")
    assert report.index("The paper's claims on our suite") < head < report.index("## Figures")
    assert "| commit |" in report[head:] and "| motion_saliency |" in report[head:]
    assert not [f for f in default_report[1] if "remedy_claims" in f]      # the default report has no such section


def test_other_tables(study, default_report):
    uri, _, _, _ = study
    out, _ = default_report
    t2 = (out / "tables/table2_colosseum.md").read_text()
    assert "All Perturbations" in t2 and "MO-COLOR" in t2 and "RLBench" in t2 and "Avg. rank" in t2
    full = next(line for line in t2.splitlines() if line.startswith("| full |"))
    assert "**1.00**" in full                      # full is best in every setting: average rank 1
    t3 = (out / "tables/table3_color_inversion.tex").read_text()
    assert r"\cmidrule(lr){2-3}" in t3 and "Train" in t3 and "Test" in t3 and "w/o CIB" in t3
    t3md = (out / "tables/table3_color_inversion.md").read_text()
    assert "Train stack_cups" in t3md and "| wo_cib |" in t3md
    samp = (out / "tables/sampling_replay.md").read_text()
    assert "| conventional | 40.00 MB | 20.00 MB | 1.50 MB | 1,200 |" in samp and "411 GB" in samp
    # optimized: 15% of the files; sampling alone 5 / 20 MB = 25% in the same layout; with the compact one 2%
    assert "| optimized | 6.00 MB | 5.00 MB | 400.00 kB | 450 | 150 | 300 | 15% | 25% | 2% |" in samp
    tr = (out / "tables/sampling_training.md").read_text()
    # validation success (half the training seeds'): baseline ends at 25 %; full reaches it at step 60 (60 s of
    # its 90 s), baseline itself at step 90 (180 s)
    assert "Final validation success" in tr
    assert "| full | optimized | 90 s | **40.0** | 60 s |" in tr
    assert "| baseline | conventional | 3.0 min | 25.0 | 3.0 min |" in tr
    cl = (out / "tables/cleaning_remedies.md").read_text()
    # the conventional replay ran without cleaning (no counts); full 80 % vs wo_motion_saliency 70 %
    paired = paired_comparison(load_study(EXP, uri).paired("wo_motion_saliency", "rlbench"))
    assert paired["verdict"] == REPRODUCED
    p = "<0.001" if paired["pvalue"] < 0.001 else f"{paired['pvalue']:.3f}"
    assert (f"| motion_saliency | {MISSING} | 12 | episodes_changed=4 | +10.0 pts [{-paired['ci'][1]:.1f}, "
            f"{-paired['ci'][0]:.1f}] all tasks (put_item_in_drawer not evaluated), p = {p} | 60% → 100% "
            "(put item in drawer) |") in cl
    assert f"| via_points | {MISSING} | 0 | episodes_changed=0 |" in cl


def test_latest_parent_by_default_and_missing_experiment(study):
    uri, parent, old, _ = study
    assert load_study(EXP, uri).parent_id == parent
    s_old = load_study(EXP, uri, parent_run_id=old)
    assert s_old.evals == [] and "| full |" not in to_markdown(table1_rlbench(s_old))
    with pytest.raises(LookupError):
        load_study("no-such-experiment", uri)


def test_report_logged_to_parent(study):
    uri, parent, _, base = study
    compile_report(EXP, base / "t4", tracking_uri=uri, log_to_parent=True)
    t = Tracker(uri, EXP)
    names = {a.path for a in t.client.list_artifacts(parent, "report")}
    assert "report/report.md" in names and "report/tables" in names
    assert json.dumps(sorted(names))


def test_command_line(study, capsys):
    from tgm_reports.compile import main

    uri, parent, _, base = study
    assert main(["--experiment", EXP, "--out", str(base / "cli"), "--tracking-uri", uri]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert "tables/table2_colosseum.tex" in printed and (base / "cli" / "report.md").exists()


def test_the_report_names_the_run_that_made_it(study):
    """Command (rebuilt from the study run's parameters), commit, machine, start and wall time head the report;
    ``markdown`` names its Markdown file (docs/RESULTS.md)."""
    from tgm.track.lineage import git_state

    uri, parent, _, base = study
    written = compile_report(EXP, base / "prov", tracking_uri=uri, parent_run_id=parent, markdown="RESULTS.md")
    assert "RESULTS.md" in written and not (base / "prov" / "report.md").exists()
    md = (base / "prov" / "RESULTS.md").read_text()
    cmd = next(line for line in md.splitlines() if line.startswith("| command |"))
    assert f"`tgm ablate --preset smoke --experiment {EXP} --variants {','.join(EVAL_LEVEL)} --set eval.episodes=5 " \
           "--set-variant wo_cib:model.cib_fusion=sum`" in cmd, cmd
    sha, _ = git_state()
    assert f"| commit | `{sha[:12]}" in md and "| machine | Test CPU, 2 cores, 24.0 GiB (runner: local) |" in md
    assert "| started | 20" in md and "UTC |" in md and "| wall time |" in md
    # after the tables: the next study's design (one seed here: not computed) and how the report infers
    assert "### Sizing the next study at this study's compute" in md and "Not computed: fewer than two" in md
    assert md.index("### Sizing the next") < md.index("## Method note: the inference behind the verdicts")


# ----------------------------------------------------------------------------------- training seeds
SEED_EXP = "writer-seeds"
SEED_LEVEL = {"full": {0: 70, 1: 50, 2: 60}, "wo_ctm": {0: 60, 1: 60, 2: 50}}   # variant -> train seed -> level


def build_seed_study(uri: str, work: Path) -> str:
    """full and wo_ctm trained on seeds 0, 1, 2 (real writers, ``train_seed``); wo_cib and baseline as stores
    from before the tag: runs without ``train_seed``, wo_cib with only ``episodes.json``, baseline with metrics
    alone (no per-episode outcomes at all)."""
    from tgm.config import load_config

    t = Tracker(uri, SEED_EXP)
    parent = t.start_parent(c.study_run_name("seeds"))
    cfg = load_config("smoke", "full").model_dump(mode="json")
    for variant, levels in SEED_LEVEL.items():
        for seed, level in levels.items():
            tm = train_manifest(variant)
            if seed == 1 and variant == "full":
                tm["diagnosis"]["stack_cups"]["scenario"] = "A"
            tr = log_train(t, parent, tm, cfg, f"tk-{variant}-{seed}", "rk", "flow-2", register=False, train_seed=seed)
            edir = write_eval_dir(work, f"{variant}-s{seed}", episode_records(variant, "rlbench", "none", "test", level))
            log_evaluate(t, parent, edir, variant, "rlbench", "ek", tr, "flow-2", train_seed=seed)
    for variant, level, artifact in (("wo_cib", 40, True), ("baseline", 30, False)):
        recs = episode_records(variant, "rlbench", "none", "test", level)
        with t.child(parent, "train", c.train_run_name(variant), tags={"stage": "train", "variant": variant}) as rid:
            t.set_tags(rid, {c.diagnosis_tag("close_jar"): "B"})
        with t.child(parent, "evaluate", c.evaluate_run_name(variant, "rlbench", "none"),
                     tags={"stage": "evaluate", "variant": variant, "suite": "rlbench", "setting": "none",
                           "split": "test"}) as rid:
            t.log_metrics(rid, {c.success_metric(task, r): float(rate(level, i, r))
                                for i, task in enumerate(TASKS) for r in range(REPEATS)})
            if artifact:
                t.log_dict(rid, recs, c.EPISODES_ARTIFACT)
    t.end(parent)
    return parent


@pytest.fixture(scope="module")
def seed_study(study):
    uri, _, _, base = study
    return uri, build_seed_study(uri, base / "seed-work"), base


def test_training_seeds_pool_and_old_stores_read(seed_study):
    uri, parent, _ = seed_study
    s = load_study(SEED_EXP, uri)
    t = Tracker(uri, SEED_EXP)
    runs = {r.info.run_name: r for r in t.find_runs(parent_id=parent)}
    assert {"train/full", "train/full/seed1", "train/full/seed2", "evaluate/full/rlbench/none",
            "evaluate/full/rlbench/none/seed1", "evaluate/wo_ctm/rlbench/none/seed2"} <= set(runs)
    assert runs["train/full/seed2"].data.tags[c.TRAIN_SEED_TAG] == "2"
    assert s.train_seeds("full") == [0, 1, 2] and s.train_seeds("wo_cib") == [0]
    full = s.eval("full", "rlbench")
    assert full.train_seeds == (0, 1, 2) and full.run_name == "evaluate/full/rlbench/none"
    assert full.run_names == ("evaluate/full/rlbench/none", "evaluate/full/rlbench/none/seed1",
                              "evaluate/full/rlbench/none/seed2")
    for i, task in enumerate(TASKS):
        cell = full.tasks[task]
        assert cell.repeats == tuple(float(rate(SEED_LEVEL["full"][k], i, r)) for k in range(3) for r in range(REPEATS))
        assert cell.episodes == 3 * REPEATS * EPISODES
        # the hierarchical interval, from the records in MLflow grouped by training seed
        groups = [[rec["success"] for rec in _records_in_mlflow(t, runs[c.evaluate_run_name("full", "rlbench", "none",
                                                                                            train_seed=k)])
                   if rec["task"] == task] for k in range(3)]
        assert cell.ci == pytest.approx(success_interval(groups))
    # before the tag: seed 0, outcomes from episodes.json; without any outcomes: no interval, no pairs
    wo_cib = s.eval("wo_cib", "rlbench").tasks["close_jar"]
    assert wo_cib.ci == pytest.approx(tuple(100 * x for x in proportion_confint(12, 30, method="wilson")))
    base_cell = s.eval("baseline", "rlbench").tasks["close_jar"]
    assert base_cell.ci is None and base_cell.mean == pytest.approx(30.0) and s.paired("baseline", "rlbench") == []
    assert s.trains["wo_cib"].diagnosis == {"close_jar": "B"} and s.warnings == []


def test_training_seeds_in_the_tables(seed_study):
    uri, _, base = seed_study
    out = base / "seed-out"
    compile_report(SEED_EXP, out, tracking_uri=uri)
    s = load_study(SEED_EXP, uri)
    groups = s.paired("wo_ctm", "rlbench")
    assert len(groups) == 3 and all(len(x) == len(y) == REPEATS * EPISODES * len(TASKS) for x, y in groups)
    r = paired_comparison(groups)
    # seed 0 and 2: full one episode ahead per (task, repeat); seed 1: behind by one. Pooled, McNemar would
    # call it (p = 0.12 here, but the pairs are not independent); the seeds are three, and disagree
    assert (r["n"], r["n10"], r["n01"]) == (270, 18, 9) and r["verdict"] == INCONCLUSIVE
    assert r["mcnemar_p"] == pytest.approx(mcnemar([[0, 18], [9, 0]], exact=True).pvalue)
    md = (out / "tables/paired_vs_full.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| wo_ctm |"))
    assert "inconclusive at this size" in row
    assert f"[{r['ci'][0]:.1f}, {r['ci'][1]:.1f}]" in row and "training seeds 0, 1, 2" in md
    assert f"| baseline | full > baseline | {MISSING} |" in md
    diag = (out / "tables/diagnosis.md").read_text()
    assert "| full | healthy | healthy | healthy (seed 0), Scenario A (seed 1), healthy (seed 2) |" in diag
    assert f"| wo_cib | Scenario B | {MISSING} | {MISSING} |" in diag
    report = (out / "report.md").read_text()
    assert "Training seeds: full: 0, 1, 2; wo_ctm: 0, 1, 2" in report


def test_table1_lists_tasks_in_the_papers_column_order():
    from tgm_reports.reference import read_reference
    from tgm_reports.tables import paper_task_order

    pub = read_reference("rlbench_published.csv")
    got = paper_task_order(["stack_cups", "light_bulb_in", "close_jar", "wipe_desk", "meat_off_grill"], pub)
    assert got == ["close_jar", "meat_off_grill", "light_bulb_in", "stack_cups", "wipe_desk"]   # Screw Bulb: column 12


def _seed_records(t: Tracker, variant: str) -> dict[int, dict[tuple, bool]]:
    """{training seed: {(task, setting, evaluation seed): success}} straight from the evaluate runs' records."""
    runs = {r.info.run_name: r for r in t.find_runs()}
    return {k: {(rec["task"], rec["setting"], rec["seed"]): rec["success"]
                for rec in _records_in_mlflow(t, runs[c.evaluate_run_name(variant, "rlbench", "none", train_seed=k)])}
            for k in range(3)}


def test_seed_claims_rederived_from_the_records_in_mlflow(seed_study):
    """Three training seeds: the claims table's Δ, interval, p and verdict for full > wo_ctm re-derived from the
    episode records in MLflow (per-seed mean differences, scipy's one-sample t test with 2 df), its design for
    the paper's Δ, and the ± of Table I over the training seeds' means (labelled so)."""
    import statistics

    from tgm.evaluate.stats import detection_design

    uri, _, base = seed_study
    out = base / "seed-claims"
    compile_report(SEED_EXP, out, tracking_uri=uri)
    t = Tracker(uri, SEED_EXP)
    full, ctm = _seed_records(t, "full"), _seed_records(t, "wo_ctm")
    per_seed = []
    for k in range(3):
        keys = sorted(set(full[k]) & set(ctm[k]))
        per_seed.append(100 * sum(int(full[k][x]) - int(ctm[k][x]) for x in keys) / len(keys))
    test = ttest_1samp(per_seed, 0)
    ci = test.confidence_interval(0.95)
    rows = list(csv.DictReader(io.StringIO((out / "tables/claims.csv").read_text())))
    label = "Table I: full > wo_ctm (every task)"
    by = {x["column"]: x for x in rows if x["row"] == label}
    d = by["Δ full − variant [95% CI]"]
    assert float(d["mean"]) == pytest.approx(statistics.mean(per_seed), abs=1e-4)
    assert (float(d["ci_low"]), float(d["ci_high"])) == pytest.approx((ci.low, ci.high), abs=1e-4)
    assert float(by["p"]["mean"]) == pytest.approx(test.pvalue, rel=1e-5)
    ps = [float(x["mean"]) for x in rows if x["column"] == "p" and x["mean"]]
    holm = multipletests(ps, method="holm")[1][ps.index(float(by["p"]["mean"]))]
    assert by["Verdict (Holm)"]["text"] == claim_verdict((ci.low, ci.high), holm) == INCONCLUSIVE
    assert by["Seeds × pairs"]["text"] == "3 × 90"
    design = detection_design(2.3, paired_comparison(load_study(SEED_EXP, uri).paired("wo_ctm", "rlbench")),
                              alpha=0.05 / len(ps))
    text = by["Design for the paper's Δ (80% power)"]["text"]
    assert text.startswith(f"3 seeds × 90 pairs: power {design['power_now']:.0%}")
    assert ("no number of episodes can at 3 seeds" in text) == (design["pairs"] is None)
    # Table I: the ± is the std over the training seeds' means, and says so
    t1 = (out / "tables/table1_rlbench.md").read_text()
    # full and wo_ctm: three seeds; wo_cib and baseline: one seed's repeats (a store from before the tag)
    assert "per task, mean ± std over training seeds (each seed's mean) or evaluation repeats of one policy [" in t1
    cell = load_study(SEED_EXP, uri).eval("full", "rlbench").tasks["close_jar"]
    seed_means = [sum(rate(SEED_LEVEL["full"][k], 0, r) for r in range(REPEATS)) / REPEATS for k in range(3)]
    assert cell.seeds == pytest.approx(seed_means) and cell.std == pytest.approx(statistics.stdev(seed_means))


def test_one_value_has_no_spread():
    from tgm_reports.study import Cell, average_cells, cell_from_values
    from tgm_reports.tables import fmt

    one = cell_from_values([40.0])
    assert one.std is None and one.spread is None and fmt(one) == "40.0"
    assert fmt(average_cells([one, cell_from_values([60.0])])) == "50.0"
    assert fmt(Cell(50.0, 10.0)) == "50.0 ± 10.0"


def test_equal_compute_designs_spend_the_studys_compute():
    from tgm_reports.design import Costs, equal_compute_designs

    # 3 seeds of 100 s of training and 100 s of 25 episodes each: 600 s
    got = equal_compute_designs(Costs(3, 100.0, {"eval.episodes": 100.0}, {"eval.episodes": 25}))
    assert [(s, eps["eval.episodes"]) for s, eps, _ in got] == [(2, 50), (3, 25), (4, 12), (5, 5)]   # 6: no episode
    assert [round(share, 3) for *_, share in got] == [1.0, 1.0, 0.987, 1.0]
    # a key that would round to no episode keeps one, where that overspends by at most 10%
    two = equal_compute_designs(Costs(3, 100.0, {"eval.episodes": 80.0, "eval.colosseum_episodes": 20.0},
                                      {"eval.episodes": 25, "eval.colosseum_episodes": 2}))
    assert two[-1][:2] == (5, {"eval.episodes": 5, "eval.colosseum_episodes": 1}) and two[-1][2] == pytest.approx(1.05)


def test_design_table_from_the_studys_own_costs_and_variances(seed_study):
    """The design table of the three-seed study (full and wo_ctm, logged by the real writers): the costs are the
    trainings' wall times and the episodes' seconds in MLflow, and each power is the noncentral t's for the
    claim's own variances at that design; a one-seed study says why it has none."""
    from tgm.evaluate.stats import ALPHA, detection_power
    from tgm_reports.claims import claim_results, claim_specs
    from tgm_reports.design import study_costs, table_design

    uri, _, base = seed_study
    s = load_study(SEED_EXP, uri)
    assert study_costs(s) is None                      # wo_cib and baseline: a store without wall times
    s.variants = ["full", "wo_ctm"]
    s.evals = [e for e in s.evals if e.variant in s.variants]
    s.train_runs = {k: v for k, v in s.train_runs.items() if k[0] in s.variants}
    costs = study_costs(s)
    assert (costs.seeds, costs.train_s) == (3, 180.0)                 # 90 s per variant and seed
    assert costs.episodes == {"eval.episodes": EPISODES}
    assert costs.eval_s == {"eval.episodes": pytest.approx(2 * len(TASKS) * REPEATS * EPISODES * 0.5)}
    t = table_design(s)
    specs = claim_specs(s)
    results = claim_results(s, specs)
    (spec, (_, r)), = [(sp, x) for sp, x in zip(specs, results) if sp["paper"] is not None]
    rows = dict(t.blocks[0].rows)
    this = rows["3 training seeds (this study)"]
    assert this[0] == EPISODES and this[2].text == "100%"
    want = 100 * detection_power(spec["paper"].delta / 100, 3, r["pairs_per_seed"], r["within_var"],
                                 r["between_var"], ALPHA / sum(x is not None for _, x in results))
    assert this[3].value == pytest.approx(want) and this[4].value == pytest.approx(want)
    two = rows["2 training seeds"]
    assert two[0] > EPISODES and two[3].value == pytest.approx(100 * detection_power(
        spec["paper"].delta / 100, 2, r["pairs_per_seed"] * two[0] / EPISODES, r["within_var"], r["between_var"],
        ALPHA / sum(x is not None for _, x in results)))
    assert any("`tgm ablate --preset study --train-seeds " in n for n in t.notes)
    one = table_design(load_study(EXP, uri))
    assert not one.blocks and "Not computed" in one.notes[0]


def test_outcomes_without_seconds_read_them_from_the_episode_records(study):
    """A store from before outcomes.json had the episode's seconds: the reader takes them from episodes.json, and
    keeps the outcomes (without seconds) where that was not logged."""
    from tgm_reports.study import _outcomes

    uri = study[0]
    t = Tracker(uri, "writer-old-outcomes")
    parent = t.start_parent(c.study_run_name("old"))
    recs = episode_records("full", "rlbench", "none", "test", 50)
    body = c.outcomes_payload(recs)
    old = {"fields": body["fields"][:-1], "rows": [row[:-1] for row in body["rows"]]}
    runs = []
    for with_records in (True, False):
        with t.child(parent, "evaluate", f"evaluate/full/rlbench/none/{with_records}",
                     tags={"stage": "evaluate", "variant": "full"}) as rid:
            t.log_dict(rid, old, c.OUTCOMES_ARTIFACT)
            if with_records:
                t.log_dict(rid, recs, c.EPISODES_ARTIFACT)
        runs.append(t.client.get_run(rid))
    t.end(parent)
    full, bare = (_outcomes(t.client, r, 0) for r in runs)
    assert len(full) == len(bare) == len(recs) and sorted(o[:7] for o in full) == sorted(o[:7] for o in bare)
    assert {o.seconds for o in full} == {0.5} and {o.seconds for o in bare} == {None}
