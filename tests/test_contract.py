"""tgm.track.contract: the names are exactly those existing MLflow stores hold, every name parses back, and the
domain constants the tables use have one home each."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tgm.track import contract as c

ROOT = Path(__file__).resolve().parent.parent


def test_names_are_the_stored_ones():
    assert c.study_run_name("quick") == "ablation/quick"
    assert c.demos_run_name() == "demos"
    assert c.replay_run_name("optimized") == "replay/optimized"
    assert c.train_run_name("wo_cib") == "train/wo_cib"
    assert c.evaluate_run_name("full", "rlbench", "none") == "evaluate/full/rlbench/none"
    assert c.evaluate_run_name("full", "rlbench", "none", "train") == "evaluate/full/rlbench/none/train"
    assert c.evaluate_run_name("wo_ctm", "colosseum", "all_factors", "test") == "evaluate/wo_ctm/colosseum/all_factors"
    assert c.success_metric("stack_cups", 1) == "success/stack_cups/repeat_1"
    assert c.single_success_metric("close_jar") == "success/close_jar"
    assert (c.success_mean_metric("t"), c.success_std_metric("t"), c.success_n_metric("t")) == \
        ("success_mean/t", "success_std/t", "success_n/t")
    assert c.study_success_metric("full") == "success_avg/full"
    assert c.train_success_metric("close_jar") == "train_success/close_jar"
    assert c.diagnosis_tag("close_jar") == "diagnosis/close_jar"
    assert c.samples_metric("demo_aug") == "samples/demo_aug"
    assert c.cleaning_metric("ik_retreat") == "cleaning/ik_retreat/num_changed"
    assert c.episodes_metric("t") == "episodes/t" and c.failed_discarded_metric("t") == "failed_discarded/t"
    assert c.keyframe_agreement_metric("recall") == "keyframe_agreement/recall"
    assert (c.SUCCESS_AVG, c.WALL_TIME, c.ELAPSED, c.LOSS, c.BYTES, c.SAMPLES) == \
        ("success_avg", "wall_time_s", "elapsed_s", "loss", "bytes", "samples")
    assert c.TRAIN_SERIES == ("loss", "loss_heatmap1", "stage1_error_m", "rotation_acc")
    assert c.HISTOGRAM_ARTIFACT == "temporal_histogram.json"
    assert (c.OUTCOMES_ARTIFACT, c.EPISODES_ARTIFACT) == ("outcomes.json", "episodes.json")
    assert c.OUTCOME_FIELDS == ("task", "setting", "repeat", "episode", "seed", "success", "seconds")
    assert (c.TRAIN_SEED_TAG, c.DEFAULT_TRAIN_SEED) == ("train_seed", 0)
    assert (c.PARENT_STAGE, c.PARENT_TAG) == ("study", "mlflow.parentRunId")
    assert c.STAGES == ("demos", "replay", "train", "evaluate", "report")


@pytest.mark.parametrize("task", ["close_jar", "insert_onto_square_peg", "t-1"])
def test_every_name_parses_back(task):
    for r in (0, 3, 12):
        assert c.parse_success_metric(c.success_metric(task, r)) == (task, r)
    assert c.parse_single_success_metric(c.single_success_metric(task)) == task
    assert c.parse_success_mean_metric(c.success_mean_metric(task)) == task
    assert c.parse_train_success_metric(c.train_success_metric(task)) == task
    assert c.parse_cleaning_metric(c.cleaning_metric(task)) == (task, "num_changed")
    assert c.parse_cleaning_metric(c.cleaning_metric(task, "dropped")) == (task, "dropped")


def test_parsers_reject_other_names():
    for name in ("success_avg", "success_avg/full", "success/a/b", "success/a/repeat_x", "train_success",
                 "samples/keyframe", "cleaning/x", "loss"):
        assert c.parse_success_metric(name) is None
    assert c.parse_single_success_metric(c.success_metric("a", 0)) is None
    assert c.parse_single_success_metric("success_avg") is None
    assert c.parse_success_mean_metric("success_std/a") is None
    assert c.parse_train_success_metric("success/a") is None
    assert c.parse_cleaning_metric("cleaning/x") is None and c.parse_cleaning_metric("samples/a/b") is None


def test_instance_key_defaults():
    assert c.instance_key({"stage": "evaluate", "variant": "full", "suite": "rlbench"}) == \
        ("evaluate", "full", "rlbench", "none", "test", None, 0)
    assert c.instance_key({"stage": "replay", "strategy": "optimized"}) == \
        ("replay", None, None, "none", "test", "optimized", 0)
    assert c.instance_key({"stage": "train", "variant": "full", "train_seed": "2"})[-1] == 2


def test_training_seed_names():
    """Seed 0 keeps the names stores hold already; other seeds get a suffix, and a tag the reader groups by."""
    assert c.train_run_name("full", 0) == "train/full" and c.train_run_name("full", 2) == "train/full/seed2"
    assert c.evaluate_run_name("full", "rlbench", "none", "test", 1) == "evaluate/full/rlbench/none/seed1"
    assert c.evaluate_run_name("full", "rlbench", "none", "train", 3) == "evaluate/full/rlbench/none/train/seed3"
    assert c.evaluate_run_name("full", "colosseum", "mo_color", train_seed=0) == "evaluate/full/colosseum/mo_color"
    assert c.train_seed_of({}) == 0 and c.train_seed_of({"train_seed": "4"}) == 4
    assert c.train_seed_of({"train_seed": "x"}) == 0
    assert c.parse_diagnosis_tag(c.diagnosis_tag("close_jar")) == "close_jar"
    assert c.parse_diagnosis_tag("diagnosis") is None and c.parse_diagnosis_tag("variant") is None


def test_outcomes_round_trip():
    recs = [{"task": "b", "setting": "none", "repeat": 1, "episode": 0, "seed": 7, "success": True, "events": {},
             "wall_time_s": 2.4137},
            {"task": "a", "perturbation": "mo_color", "repeat": 0, "episode": 1, "seed": 3, "success": False},
            {"task": "a", "setting": "mo_color", "repeat": 0, "episode": 0, "seed": 2, "success": 1}]
    body = c.outcomes_payload(recs)
    assert body == {"fields": list(c.OUTCOME_FIELDS),
                    "rows": [["a", "mo_color", 0, 0, 2, 1, None], ["a", "mo_color", 0, 1, 3, 0, None],
                             ["b", "none", 1, 0, 7, 1, 2.41]]}
    parsed = c.parse_outcomes(body)
    assert parsed[2] == {"task": "b", "setting": "none", "repeat": 1, "episode": 0, "seed": 7, "success": True,
                         "seconds": 2.41}
    # a store from before the episode's seconds were logged
    old = {"fields": list(c.OUTCOME_FIELDS[:-1]), "rows": [row[:-1] for row in body["rows"]]}
    assert [o["seconds"] for o in c.parse_outcomes(old)] == [None, None, None]
    # the full records (episodes.json) parse to the same outcomes
    def key(o):
        return (o["task"], o["seed"])

    full = sorted(c.parse_outcomes(recs), key=key)
    assert full[-1]["seconds"] == 2.4137
    assert [o | {"seconds": None} for o in full] == [o | {"seconds": None} for o in sorted(parsed, key=key)]
    assert c.parse_outcomes([{"task": "a", "seed": 1, "success": False}])[0]["setting"] == "none"


def test_writers_and_reader_build_no_names_themselves():
    """The metric and run names of the writers and the reader come from the contract, not string literals."""
    literal = re.compile(r"""["'](success|train_success|cleaning|samples|episodes|evaluate|train|replay)/""")
    for rel in ("tgm/track/stages.py", "reports/study.py", "reports/tables.py", "reports/plots.py"):
        src = (ROOT / rel).read_text()
        assert not literal.search(src), f"{rel} builds a name itself: {literal.search(src).group(0)}"


def test_domain_constants_have_one_home():
    from tgm.config import VARIANTS, CleaningConfig
    from tgm.data.cleaning import REMEDIES
    from tgm_reports import tables
    from tgm.sim.colors import DARK_TASKS
    from tgm.sim.tasks import TASK_NAMES

    assert REMEDIES == ("motion_saliency", "ik_retreat", "via_points", "curvature_peaks", "clearance_offset")
    assert REMEDIES == tuple(CleaningConfig.model_fields) and tables.REMEDIES is REMEDIES
    assert DARK_TASKS == ("stack_cups", "setup_chess") and set(DARK_TASKS) <= set(TASK_NAMES)
    assert tables.table3_tasks() == DARK_TASKS and tables.VARIANT_ORDER is VARIANTS
    assert tables.CIB_VARIANTS == ("full", "wo_cib", "depth_branch")


def test_table3_train_split_tasks():
    from tgm_flows.plan import train_split_tasks

    quick = ["close_jar", "stack_cups", "setup_chess", "meat_off_grill"]
    assert train_split_tasks("full", quick) == ["stack_cups", "setup_chess"]
    assert train_split_tasks("wo_cib", quick) == ["stack_cups", "setup_chess"]
    assert train_split_tasks("depth_branch", ["setup_chess"]) == ["setup_chess"]
    assert train_split_tasks("wo_ctm", quick) == [] and train_split_tasks("baseline", quick) == []
    assert train_split_tasks("full", ["close_jar"]) == []


def test_reports_import_no_simulator():
    """The report command's stdout is JSON: the tables' constants must not pull in pybullet (it prints)."""
    import subprocess
    import sys

    code = "import sys, tgm_reports.compile; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
