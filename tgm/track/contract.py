"""The MLflow naming contract: the run names, tags and metric names the stage writers (``tgm.track.stages``)
log and the study reader (``tgm.reports.study``) parses back. Both sides build and parse names here only.

All success figures are PERCENT (0-100). All runs of one study live in one experiment; the ablation flow's
parent run has tag ``stage=study``; every stage run is a descendant through tag ``mlflow.parentRunId``
(``Tracker.start_child`` sets both). Only FINISHED runs are read; when one stage instance (``instance_key``)
has several runs (a retry), the latest finished one wins. A variant with runs but no finished result shows
"—" (missing).

evaluate runs   tags:    stage=evaluate, variant=<full|wo_ctm|...>, suite=<rlbench|colosseum>,
                         setting=<none|mo_color|ro_color|...|all_factors> (``none`` = unperturbed),
                         split=<test|train> (test = held-out seeds; train = training seeds)
                metrics: success/<task>/repeat_<r>   one value per repeat r = 0, 1, ...  (written), or, read
                         only: success_mean/<task>, success_std/<task> [, success_n/<task>], or success/<task>;
                         success_avg (mean over tasks of the per-task mean)
                run name: evaluate/<variant>/<suite>/<setting>[/<split> unless test]
train runs      tags:    stage=train, variant, [strategy=<conventional|optimized>]; tag or param hardware
                         (e.g. "1xCPU core"); diagnosis/<task> (Scenario A/B/C); run name train/<variant>
                metrics: loss, loss_heatmap1, stage1_error_m, rotation_acc (by step), train_success/<task>
                         (percent, by step), elapsed_s (wall seconds since the start of training, by step, where
                         train_success is logged), wall_time_s (total), samples_per_s, parameters,
                         success_avg (mean test success, used to pick the champion)
replay runs     tags:    stage=replay, strategy=<conventional|optimized>; run name replay/<strategy>
                metrics: bytes, samples, build_seconds, samples/<kind> (keyframe, demo_aug),
                         cleaning/<remedy>/num_changed (+ any cleaning/<remedy>/<count>)
                artifact temporal_histogram.json: {"<keyframe position>": <sample count>, ...}
demos run       run name demos; metrics bytes, wall_time_s, episodes/<task>, failed_discarded/<task>,
                         keyframe_agreement/<k>
study run       run name ablation/<preset>; metrics wall_time_s, stage_time_s, orchestration_share,
                         success_avg/<variant>; tag failures
remedy effect   optional: evaluate runs of variant wo_<remedy> (rlbench, none, test) give the measured
                success change full - wo_<remedy>.
"""

from __future__ import annotations

import re

STAGES = ("demos", "replay", "train", "evaluate", "report")
PARENT_STAGE = "study"
PARENT_TAG = "mlflow.parentRunId"
NO_PERTURBATION = "none"          # the ``setting`` of an unperturbed evaluation
TEST_SPLIT = "test"               # held-out seeds; "train" = the training seeds
TRAIN_SPLIT = "train"
HISTOGRAM_ARTIFACT = "temporal_histogram.json"

# metric names without parameters
SUCCESS_AVG = "success_avg"
WALL_TIME = "wall_time_s"
ELAPSED = "elapsed_s"
LOSS = "loss"
TRAIN_SERIES = ("loss", "loss_heatmap1", "stage1_error_m", "rotation_acc")   # training curves, by step
BYTES = "bytes"
SAMPLES = "samples"


# ----------------------------------------------------------------------------------------------- run names
def study_run_name(preset: str) -> str:
    return f"ablation/{preset}"


def demos_run_name() -> str:
    return "demos"


def replay_run_name(strategy: str) -> str:
    return f"replay/{strategy}"


def train_run_name(variant: str) -> str:
    return f"train/{variant}"


def evaluate_run_name(variant: str, suite: str, setting: str, split: str = TEST_SPLIT) -> str:
    return f"evaluate/{variant}/{suite}/{setting}" + ("" if split == TEST_SPLIT else f"/{split}")


def instance_key(tags: dict) -> tuple:
    """The stage instance a run belongs to: (stage, variant, suite, setting, split, strategy); a retry of the
    same instance has the same key."""
    return (tags.get("stage"), tags.get("variant"), tags.get("suite"), tags.get("setting", NO_PERTURBATION),
            tags.get("split", TEST_SPLIT), tags.get("strategy"))


# ----------------------------------------------------------------------------------------------- evaluate
_REPEAT = re.compile(r"^success/(?P<task>[^/]+)/repeat_(?P<r>\d+)$")
_SINGLE = re.compile(r"^success/(?P<task>[^/]+)$")
_MEAN = re.compile(r"^success_mean/(?P<task>[^/]+)$")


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


def study_success_metric(variant: str) -> str:
    """The study run's ``success_avg/<variant>``."""
    return f"{SUCCESS_AVG}/{variant}"


# ----------------------------------------------------------------------------------------------- train
def train_success_metric(task: str) -> str:
    return f"train_success/{task}"


def parse_train_success_metric(name: str) -> str | None:
    return name.split("/", 1)[1] if name.startswith("train_success/") else None


def diagnosis_tag(task: str) -> str:
    return f"diagnosis/{task}"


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
