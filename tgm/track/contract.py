"""The MLflow naming contract: the run names, tags and metric names the stage writers (``tgm.track.stages``)
log and the study reader (``tgm_reports.study``) parses back. Both sides build and parse names here only.

All success figures are PERCENT (0-100). All runs of one study live in one experiment; the ablation flow's
parent run has tag ``stage=study``; every stage run is a descendant through tag ``mlflow.parentRunId``
(``Tracker.start_child`` sets both). Only FINISHED runs are read; when one stage instance (``instance_key``)
has several runs (a retry), the latest finished one wins. A variant with runs but no finished result shows
"—" (missing).

evaluate runs   tags:    stage=evaluate, variant=<full|wo_ctm|...>, suite=<rlbench|colosseum>,
                         setting=<none|mo_color|ro_color|...|all_factors> (``none`` = unperturbed),
                         split=<test|train> (test = held-out seeds; train = training seeds)
                         train_seed=<k> (the training seed of the policy evaluated; absent = 0)
                metrics: success/<task>/repeat_<r>   one value per repeat r = 0, 1, ...  (written), or, read
                         only: success_mean/<task>, success_std/<task> [, success_n/<task>], or success/<task>;
                         success_avg (mean over tasks of the per-task mean)
                artifacts: outcomes.json  the per-episode outcomes, compact (``outcomes_payload``):
                         {"fields": ["task", "setting", "repeat", "episode", "seed", "success", "seconds"],
                          "rows": [["close_jar", "none", 0, 0, 1000, 1, 2.41], ...]}   (success 0/1; seconds:
                         the episode's wall time, the cost the design calculator sizes a study by; older
                         stores have no seconds)
                         episodes.json  the evaluator's full records (read for the outcomes where a run has no
                         outcomes.json)
                run name: evaluate/<variant>/<suite>/<setting>[/<split> unless test][/seed<k> unless k = 0]
train runs      tags:    stage=train, variant, train_seed=<k> (absent = 0), [strategy=<conventional|optimized>];
                         tag or param hardware (e.g. "1xCPU core"); diagnosis/<task> (Scenario A/B/C);
                         run name train/<variant>[/seed<k> unless k = 0]
                metrics: loss, loss_heatmap1, stage1_error_m, rotation_acc (by step), train_success/<task>
                         (percent, by step), elapsed_s (wall seconds since the start of training, by step, where
                         train_success is logged), wall_time_s (total), samples_per_s, parameters,
                         success_avg: the variant's headline success, the success_avg of its evaluate run on
                         HEADLINE_SUITE (rlbench), split test, logged onto the train run when that evaluation is
                         logged (``log_evaluate``); the champion pick and the UI's runs table use it
replay runs     tags:    stage=replay, strategy=<conventional|optimized>; run name replay/<strategy>
                metrics: bytes, samples, build_seconds, samples/<kind> (keyframe, demo_aug),
                         cleaning/<remedy>/num_changed (+ any cleaning/<remedy>/<count>)
                artifact temporal_histogram.json: {"<keyframe position>": <sample count>, ...}
demos run       run name demos; metrics bytes, wall_time_s, episodes/<task>, failed_discarded/<task>,
                         keyframe_agreement/<k>
study run       run name ablation/<preset>; metrics wall_time_s, stage_time_s, orchestration_share,
                         success_avg/<variant>; tag failures
sweep point     a study run of ``tgm ablate --sweep KEY=V1,V2,..`` also has tags sweep.key=<KEY>,
                         sweep.value=<V>, sweep.x=<the point's x: training samples for train.steps, else V>,
                         sweep.x_label=<what x is>; one experiment holds every point (the newest finished study
                         run of each value is the point)
remedy effect   optional: evaluate runs of variant wo_<remedy> (rlbench, none, test) give the measured
                success change full - wo_<remedy>.
training seeds  runs of one variant with different train_seed tags are one variant trained on several seeds: the
                reader pools their episodes per cell, and pairs variant and full by (train seed, task, setting,
                evaluation seed). All variants of a study are evaluated on the same evaluation seeds.
"""

from __future__ import annotations

import re

STAGES = ("demos", "replay", "train", "evaluate", "report")
PARENT_STAGE = "study"
PARENT_TAG = "mlflow.parentRunId"
NOTE_TAG = "mlflow.note.content"   # a run's description in the MLflow UI
NO_PERTURBATION = "none"          # the ``setting`` of an unperturbed evaluation
TEST_SPLIT = "test"               # held-out seeds; "train" = the training seeds
TRAIN_SPLIT = "train"
HISTOGRAM_ARTIFACT = "temporal_histogram.json"
MANIFEST_ARTIFACT = "manifest.json"           # every stage run: its stage manifest
OUTCOMES_ARTIFACT = "outcomes.json"       # evaluate runs: the per-episode outcomes, compact
EPISODES_ARTIFACT = "episodes.json"       # evaluate runs: the evaluator's full episode records
OUTCOME_FIELDS = ("task", "setting", "repeat", "episode", "seed", "success", "seconds")
TRAIN_SEED_TAG = "train_seed"             # train and evaluate runs; absent = DEFAULT_TRAIN_SEED
DEFAULT_TRAIN_SEED = 0
HEADLINE_SUITE = "rlbench"                # its test success_avg is a variant's headline success (train runs too)
SWEEP_KEY_TAG, SWEEP_VALUE_TAG = "sweep.key", "sweep.value"    # a sweep point's study run
SWEEP_X_TAG, SWEEP_X_LABEL_TAG = "sweep.x", "sweep.x_label"

# metric names without parameters
SUCCESS_AVG = "success_avg"
WALL_TIME = "wall_time_s"
ELAPSED = "elapsed_s"
LOSS = "loss"
TRAIN_SERIES = ("loss", "loss_heatmap1", "stage1_error_m", "rotation_acc")   # training curves, by step
BYTES = "bytes"
SAMPLES = "samples"
CHECKER_SETUP_SECONDS = "checker_setup_seconds"   # a replay's simulator scene rebuilds for the physics checks


# ----------------------------------------------------------------------------------------------- run names
def study_run_name(preset: str) -> str:
    return f"ablation/{preset}"


def demos_run_name() -> str:
    return "demos"


def replay_run_name(strategy: str) -> str:
    return f"replay/{strategy}"


def _seed_suffix(train_seed: int) -> str:
    return "" if int(train_seed) == DEFAULT_TRAIN_SEED else f"/seed{int(train_seed)}"


def train_run_name(variant: str, train_seed: int = DEFAULT_TRAIN_SEED) -> str:
    """``train/<variant>``, and ``train/<variant>/seed<k>`` for a training seed k other than 0."""
    return f"train/{variant}" + _seed_suffix(train_seed)


def evaluate_run_name(variant: str, suite: str, setting: str, split: str = TEST_SPLIT,
                      train_seed: int = DEFAULT_TRAIN_SEED) -> str:
    return (f"evaluate/{variant}/{suite}/{setting}" + ("" if split == TEST_SPLIT else f"/{split}")
            + _seed_suffix(train_seed))


def is_headline(suite: str, split: str = TEST_SPLIT) -> bool:
    """The evaluation whose ``success_avg`` is the variant's headline success: HEADLINE_SUITE on the test split."""
    return suite == HEADLINE_SUITE and split == TEST_SPLIT


def train_seed_of(tags: dict) -> int:
    """The ``train_seed`` tag of a run; runs from before the tag (or with an unreadable one) are seed 0."""
    try:
        return int(tags.get(TRAIN_SEED_TAG, DEFAULT_TRAIN_SEED))
    except (TypeError, ValueError):
        return DEFAULT_TRAIN_SEED


def instance_key(tags: dict) -> tuple:
    """The stage instance a run belongs to: (stage, variant, suite, setting, split, strategy, train_seed); a
    retry of the same instance has the same key."""
    return (tags.get("stage"), tags.get("variant"), tags.get("suite"), tags.get("setting", NO_PERTURBATION),
            tags.get("split", TEST_SPLIT), tags.get("strategy"), train_seed_of(tags))


# ----------------------------------------------------------------------------------------------- evaluate
_REPEAT = re.compile(r"^success/(?P<task>[^/]+)/repeat_(?P<r>\d+)$")
_SINGLE = re.compile(r"^success/(?P<task>[^/]+)$")
_MEAN = re.compile(r"^success_mean/(?P<task>[^/]+)$")


def outcomes_payload(records) -> dict:
    """Episode records -> the ``outcomes.json`` body: one row per episode, fields ``OUTCOME_FIELDS``, sorted."""
    rows = []
    for r in records:
        setting = r.get("setting") or r.get("perturbation") or NO_PERTURBATION
        episode = r.get("episode")
        seconds = r.get("wall_time_s")
        rows.append([str(r["task"]), str(setting), int(r.get("repeat", 0)),
                     None if episode is None else int(episode), int(r["seed"]), int(bool(r["success"])),
                     None if seconds is None else round(float(seconds), 2)])
    rows.sort(key=lambda row: (row[0], row[1], row[2], -1 if row[3] is None else row[3], row[4]))
    return {"fields": list(OUTCOME_FIELDS), "rows": rows}


def parse_outcomes(obj) -> list[dict]:
    """An ``outcomes.json`` body, or an ``episodes.json`` list of full records -> one dict per episode with the
    keys ``OUTCOME_FIELDS`` (``success`` a bool, ``episode`` and ``seconds`` None where the record had none)."""
    if isinstance(obj, dict):
        fields = list(obj.get("fields", OUTCOME_FIELDS))
        out = [dict(zip(fields, row)) for row in obj.get("rows", [])]
    else:
        out = [{f: r.get(f) for f in OUTCOME_FIELDS} | {"setting": r.get("setting") or r.get("perturbation"),
                                                         "seconds": r.get("wall_time_s")} for r in obj]
    for o in out:
        o["setting"] = o.get("setting") or NO_PERTURBATION
        o["repeat"] = int(o.get("repeat") or 0)
        o["seed"] = int(o["seed"])
        o["episode"] = None if o.get("episode") is None else int(o["episode"])
        o["success"] = bool(o["success"])
        o["seconds"] = None if o.get("seconds") is None else float(o["seconds"])
    return out


def success_metric(task: str, repeat: int) -> str:
    return f"success/{task}/repeat_{int(repeat)}"


def parse_success_metric(name: str) -> tuple[str, int] | None:
    """``success/<task>/repeat_<r>`` -> (task, r); None for any other name."""
    m = _REPEAT.match(name)
    return (m["task"], int(m["r"])) if m else None


def single_success_metric(task: str) -> str:
    return f"success/{task}"


def parse_single_success_metric(name: str) -> str | None:
    m = _SINGLE.match(name)
    return m["task"] if m else None


def success_mean_metric(task: str) -> str:
    return f"success_mean/{task}"


def success_std_metric(task: str) -> str:
    return f"success_std/{task}"


def success_n_metric(task: str) -> str:
    return f"success_n/{task}"


def parse_success_mean_metric(name: str) -> str | None:
    m = _MEAN.match(name)
    return m["task"] if m else None


TASK_TAGS_PREFIX = "task_tags/"    # the demos run's task_tags/<task> = its tags, comma-separated


def task_tags_tag(task: str) -> str:
    return f"{TASK_TAGS_PREFIX}{task}"


def parse_task_tags(tags: dict) -> dict[str, tuple[str, ...]]:
    """{task: its tags} from a demos run's tags."""
    return {k[len(TASK_TAGS_PREFIX):]: tuple(t for t in v.split(",") if t) for k, v in tags.items()
            if k.startswith(TASK_TAGS_PREFIX)}


def study_success_metric(variant: str) -> str:
    """The study run's ``success_avg/<variant>``."""
    return f"{SUCCESS_AVG}/{variant}"


# ----------------------------------------------------------------------------------------------- train
def train_success_metric(task: str) -> str:
    return f"train_success/{task}"


def val_success_metric(task: str) -> str:
    """In-training closed-loop success on validation seeds (the held-out side of the Scenario C diagnosis)."""
    return f"val_success/{task}"


def parse_train_success_metric(name: str) -> str | None:
    return name.split("/", 1)[1] if name.startswith("train_success/") else None


def parse_val_success_metric(name: str) -> str | None:
    return name.split("/", 1)[1] if name.startswith("val_success/") else None


def diagnosis_tag(task: str) -> str:
    return f"diagnosis/{task}"


def parse_diagnosis_tag(name: str) -> str | None:
    """``diagnosis/<task>`` -> task; None for any other tag."""
    return name.split("/", 1)[1] if name.startswith("diagnosis/") and name.count("/") == 1 else None


# ----------------------------------------------------------------------------------------------- replay
def samples_metric(kind: str) -> str:
    return f"samples/{kind}"


def cleaning_metric(remedy: str, count: str = "num_changed") -> str:
    return f"cleaning/{remedy}/{count}"


def parse_cleaning_metric(name: str) -> tuple[str, str] | None:
    """``cleaning/<remedy>/<count>`` -> (remedy, count); None for any other name."""
    parts = name.split("/", 2)
    return (parts[1], parts[2]) if len(parts) == 3 and parts[0] == "cleaning" else None


# ----------------------------------------------------------------------------------------------- demos
def episodes_metric(task: str) -> str:
    return f"episodes/{task}"


def failed_discarded_metric(task: str) -> str:
    return f"failed_discarded/{task}"


def keyframe_agreement_metric(key: str) -> str:
    return f"keyframe_agreement/{key}"
