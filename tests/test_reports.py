"""reports/: tables and plots compiled from a small SYNTHETIC study written through tgm.track into a temporary
SQLite MLflow store. All numbers here are made-up test data."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import shutil

import pytest
from mlflow_helpers import fresh_store, template_db

from tgm.reports import compile_report, load_study
from tgm.reports.tables import MISSING, PUBLISHED_LABEL, table1_rlbench, to_markdown
from tgm.track import Tracker

pytestmark = pytest.mark.integration
EXP = "synthetic-study"
TASKS = ("close_jar", "setup_chess", "stack_cups")
# synthetic per-variant success level (percent); wo_itm fails in training and has no results at all
LEVEL = {"full": 80.0, "wo_ctm": 70.0, "wo_cib": 60.0, "depth_branch": 65.0, "baseline": 50.0,
         "wo_motion_saliency": 72.0}


def _reps(base: float, task_i: int) -> list[float]:
    return [min(100.0, base + 4 * task_i + d) for d in (-2.0, 0.0, 2.0)]


def _evaluate(t: Tracker, parent: str, variant: str, suite: str, setting: str, split: str, level: float):
    rid = t.start_child(parent, "evaluate", f"evaluate/{variant}/{suite}/{setting}/{split}",
                        tags={"variant": variant, "suite": suite, "setting": setting, "split": split})
    metrics = {}
    for i, task in enumerate(TASKS):
        for r, v in enumerate(_reps(level, i)):
            metrics[f"success/{task}/repeat_{r}"] = v
    t.log_metrics(rid, metrics)
    t.end(rid)


def build_study(uri: str) -> tuple[str, str]:
    t = Tracker(uri, EXP)
    old = t.start_parent("older-study")           # an earlier study that the default must not pick
    t.end(old)
    parent = t.start_parent("ablation-synthetic", params={"preset": "smoke"})
    for strategy, size, kf, da in (("conventional", 40e6, 900, 300), ("optimized", 6e6, 150, 300)):
        rid = t.start_child(parent, "replay", f"replay/{strategy}", tags={"strategy": strategy})
        t.log_metrics(rid, {"bytes": size, "samples": kf + da, "samples/keyframe": kf, "samples/demo_aug": da,
                            "cleaning/motion_saliency/num_changed": 12 if strategy == "optimized" else 0,
                            "cleaning/motion_saliency/dropped": 12,
                            "cleaning/ik_retreat/num_changed": 3})
        t.log_dict(rid, {str(k): (kf // 5) * (1 + (strategy == "conventional") * k) for k in range(5)},
                   "temporal_histogram.json")
        t.end(rid)
    for variant, level in LEVEL.items():
        rid = t.start_child(parent, "train", f"train/{variant}", tags={"variant": variant, "hardware": "1xCPU"})
        t.log_metric_series(rid, "loss", [(s, 2.0 / (1 + s)) for s in range(0, 100, 10)])
        for task in TASKS:
            t.log_metric_series(rid, f"train_success/{task}", [(s, level * s / 90) for s in range(0, 100, 10)])
        t.log_metric_series(rid, "elapsed_s", [(s, s * (2.0 if variant == "baseline" else 1.0))
                                               for s in range(0, 100, 10)])
        t.log_metrics(rid, {"wall_time_s": 180.0 if variant == "baseline" else 90.0})
        t.end(rid)
    rid = t.start_child(parent, "train", "train/wo_itm", tags={"variant": "wo_itm"})
    t.end(rid, "FAILED")
    # a failed attempt before the successful retry of the same stage instance
    rid = t.start_child(parent, "evaluate", "evaluate/full/rlbench/none/test",
                        tags={"variant": "full", "suite": "rlbench", "setting": "none", "split": "test"})
    t.log_metrics(rid, {"success/close_jar/repeat_0": 0.0})
    t.end(rid, "FAILED")
    for variant, level in LEVEL.items():
        _evaluate(t, parent, variant, "rlbench", "none", "test", level)
        if variant in ("full", "wo_cib", "depth_branch"):
            _evaluate(t, parent, variant, "rlbench", "none", "train", level + 10)
        if variant in ("full", "wo_ctm", "baseline"):
            for k, setting in enumerate(("none", "mo_color", "all_factors")):
                _evaluate(t, parent, variant, "colosseum", setting, "test", level - 10 * k)
    t.end(parent)
    return parent, old


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    base = tmp_path_factory.mktemp("reports")
    uri = fresh_store(template_db(tmp_path_factory), base / "store")
    parent, old = build_study(uri)
    return uri, parent, old, base


def _digest(d):
    return {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def test_compile_and_regenerate_identically(study):
    uri, parent, _, base = study
    out = base / "out"
    written = compile_report(EXP, out, tracking_uri=uri)
    assert {"tables/table1_rlbench.md", "tables/table1_rlbench.tex", "tables/table1_rlbench.csv",
            "tables/table2_colosseum.md", "tables/table3_color_inversion.tex", "tables/sampling_replay.md",
            "tables/sampling_training.csv", "tables/cleaning_remedies.md", "figures/training_curves.png",
            "figures/rlbench_tasks.png", "figures/colosseum_settings.png", "figures/replay_size.png",
            "figures/temporal_histogram.png", "report.md"} <= set(written)
    first = _digest(out)
    shutil.rmtree(out)
    compile_report(EXP, out, tracking_uri=uri, parent_run_id=parent)
    assert _digest(out) == first
    for png in out.glob("figures/*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and b"Software" not in png.read_bytes()


def test_table1_contents(study):
    uri, parent, _, base = study
    out = base / "t1"
    compile_report(EXP, out, tracking_uri=uri)
    md = (out / "tables/table1_rlbench.md").read_text()
    for v in ("full", "wo_ctm", "wo_cib", "depth_branch", "baseline", "wo_itm"):
        assert f"| {v} |" in md
    assert PUBLISHED_LABEL in md and "| BridgeVLA |" in md and "| TGM-VLA |" in md
    # full is best on every task in our block: its mean ± std (std over 3 repeats of ±2 = 2.0) is bold
    full_row = next(line for line in md.splitlines() if line.startswith("| full |"))
    assert "**80.0 ± 2.0**" in full_row and "**84.0 ± 2.0**" in full_row and "1xCPU" in full_row
    wo_itm = next(line for line in md.splitlines() if line.startswith("| wo_itm |"))
    assert wo_itm.count(MISSING) >= 4 and "**" not in wo_itm
    # the failed evaluate attempt (0 %) was superseded by the finished retry
    assert "| 0.0" not in full_row
    report = (out / "report.md").read_text()
    assert "`train/wo_itm`" in report and "`evaluate/full/rlbench/none/test`" not in report
    tex = (out / "tables/table1_rlbench.tex").read_text()
    assert all(r in tex for r in (r"\toprule", r"\midrule", r"\bottomrule"))
    assert r"\textbf{80.0 $\pm$ 2.0}" in tex and r"\textit{published (RLBench/CoppeliaSim)}" in tex
    rows = list(csv.DictReader(io.StringIO((out / "tables/table1_rlbench.csv").read_text())))
    pub = [r for r in rows if r["source"] == PUBLISHED_LABEL and r["row"] == "TGM-VLA" and r["column"] == "stack_cups"]
    assert pub and pub[0]["mean"] == "87.0000"
    miss = [r for r in rows if r["row"] == "wo_itm" and r["column"] == "close_jar"]
    assert miss[0]["text"] == MISSING and miss[0]["mean"] == ""


def test_other_tables(study):
    uri, parent, _, base = study
    out = base / "t2"
    compile_report(EXP, out, tracking_uri=uri)
    t2 = (out / "tables/table2_colosseum.md").read_text()
    assert "All Perturbations" in t2 and "MO-COLOR" in t2 and "RLBench" in t2 and "Avg. rank" in t2
    full = next(line for line in t2.splitlines() if line.startswith("| full |"))
    assert "**1.00**" in full                      # full is best in every setting: average rank 1
    t3 = (out / "tables/table3_color_inversion.tex").read_text()
    assert r"\cmidrule(lr){2-3}" in t3 and "Train" in t3 and "Test" in t3 and "w/o CIB" in t3
    t3md = (out / "tables/table3_color_inversion.md").read_text()
    assert "Train stack_cups" in t3md and "| wo_cib |" in t3md
    samp = (out / "tables/sampling_replay.md").read_text()
    assert "| conventional | 40.00 MB | 1,200 |" in samp and "15%" in samp and "411 GB" in samp
    tr = (out / "tables/sampling_training.md").read_text()
    # baseline ends at 50 %: full reaches it at step 60 (elapsed 60 s); baseline itself at 90 steps x 2 s
    assert "| full | optimized | 90 s | **80.0** | 60 s |" in tr
    assert "| baseline | conventional | 3.0 min | 50.0 | 3.0 min |" in tr
    cl = (out / "tables/cleaning_remedies.md").read_text()
    assert "| motion_saliency | 0 | 12 | dropped=12 | +8.0 pts | 60% → 100% (put item in drawer) |" in cl
    assert f"| via_points | {MISSING} | {MISSING} |" in cl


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
    from tgm.reports.compile import main

    uri, parent, _, base = study
    assert main(["--experiment", EXP, "--out", str(base / "cli"), "--tracking-uri", uri]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert "tables/table2_colosseum.tex" in printed and (base / "cli" / "report.md").exists()
