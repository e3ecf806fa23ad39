"""Typed configuration with strict keys.

One ``ExperimentConfig`` holds every stage's section. It is built as
``defaults (here) <- ablations/presets/<preset>.yaml <- ablations/variants/<variant>.yaml <- overrides``;
presets state only scale and shared hyperparameters (never a method choice, never a key a variant file sets:
``tests/test_variants.py``), variants only their difference from ``full``. Any unknown key, at any depth, is an
error that names the valid keys, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

ABLATIONS_DIR = Path(str(resources.files("tgm_ablations")))   # the top-level ablations/, shipped in the wheel
PRESETS = ("smoke", "quick", "study", "standard", "paper", "tests")   # the files of ablations/presets (tests/test_variants.py)
# the six of Tables I-III, then full with one Sec. III-A cleaning remedy off (the remedy table's measured column)
REMEDY_VARIANTS = ("wo_motion_saliency", "wo_ik_retreat", "wo_via_points", "wo_curvature_peaks", "wo_clearance_offset")
MODEL_VARIANTS = ("full", "wo_ctm", "wo_itm", "wo_cib", "depth_branch", "baseline")   # Tables I-III; a study's default
VARIANTS = (*MODEL_VARIANTS, *REMEDY_VARIANTS)


class ConfigError(ValueError):
    """A configuration problem, phrased for the person who typed it."""


# Ranges of the numeric keys: a value outside its range is refused when the config is built, before any work
# (train.steps=0 would train nothing and log an untrained policy's 0% as a result; lr=nan diverges at step 1)
PosInt = Annotated[int, Field(ge=1, strict=True)]
NonNegInt = Annotated[int, Field(ge=0, strict=True)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
# names that become folder and MLflow names: letters, digits, "_", ".", "-", never "..", never a leading "."
NAME_PATTERN = r"^(?!.*\.\.)[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}$"


def _safe_name(name: str) -> str:
    if re.fullmatch(NAME_PATTERN, name) is None:
        raise ValueError(f"{name!r} is not a valid name: use letters, digits, '_', '.', '-' (no '..', no '/', "
                         f"not starting with '.')")
    return name


SafeName = Annotated[str, AfterValidator(_safe_name)]


def check_name(name: str, what: str) -> str:
    """``name`` when it is safe to put in a path (``NAME_PATTERN``), else a ``ConfigError`` naming ``what``."""
    if not isinstance(name, str) or re.fullmatch(NAME_PATTERN, name) is None:
        raise ConfigError(f"{what} {name!r} is not a valid name: use letters, digits, '_', '.', '-' "
                          f"(no '..', no '/', not starting with '.')")
    return name


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    @model_validator(mode="before")
    @classmethod
    def _reject_unknown_keys(cls, data: Any):
        if isinstance(data, dict):
            unknown = sorted(set(data) - set(cls.model_fields))
            if unknown:
                raise ValueError(
                    f"unknown key(s) {unknown} in {cls.__name__}; valid keys: {sorted(cls.model_fields)}")
        return data


class SimConfig(Strict):
    """Every environment (demos, in-training checks, evaluation) is built from this section
    (``tgm.sim.env.env_options``)."""
    image_size: Annotated[int, Field(ge=16, le=2048, strict=True)] = 128
    cameras: Annotated[list[Literal["front", "left_shoulder", "right_shoulder", "wrist"]], Field(min_length=1)] = ["front", "left_shoulder", "right_shoulder", "wrist"]
    control_hz: PosFloat = 5.0          # rate at which frames are recorded
    physics_hz: PosFloat = 240.0
    max_episode_keyframes: PosInt = 25   # a demo whose expert needs more keyframes is discarded (RLBench's limit)
    ik_iterations: PosInt = 100


    @model_validator(mode="after")
    def _physics_at_least_control_rate(self):
        if self.physics_hz < self.control_hz:
            raise ValueError(f"physics_hz ({self.physics_hz}) must be at least control_hz ({self.control_hz})")
        return self


class DemoConfig(Strict):
    tasks: Annotated[list[SafeName], Field(min_length=1)] = ["stack_blocks"]
    episodes_per_task: PosInt = 10
    seed: NonNegInt = 0
    workers: PosInt = 2
    max_attempts_factor: Annotated[float, Field(ge=1, allow_inf_nan=False)] = 2.0  # give up on a task after this many times the requested attempts
    # every variation gets ceil(episodes / variations) demos at most (seeds of a full variation are skipped), as
    # RLBench collects demos per variation; false: the first seeds whatever their variations
    balance_variations: bool = True
    # each scene recorded once per object its instruction can name (Task.namings: stack_cups' cups of a unique
    # colour), the expert replanned onto it, so the layout alone never tells the target: docs/decisions.md
    name_each: bool = False


class MotionSaliencyConfig(Strict):
    enabled: bool = True
    threshold_m: NonNegFloat = 0.05


class IKRetreatConfig(Strict):
    enabled: bool = True
    alpha: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.85               # fraction of the demonstrated approach kept, in [0.8, 0.9]
    perturbation_m: NonNegFloat = 0.02      # IK feasibility probed under perturbations of this size


class ViaPointConfig(Strict):
    enabled: bool = True
    clearance_m: NonNegFloat = 0.03
    max_candidates: PosInt = 32          # demonstrated frames tried as via-points (highest first)


class CurvaturePeakConfig(Strict):
    enabled: bool = True
    tasks: list[SafeName] = ["wipe_desk"]
    max_points: NonNegInt = 6               # inserted keyframes per episode at most (strongest peaks first)
    min_angle_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 45.0       # turning angle that makes a peak
    spacing_m: PosFloat = 0.005          # arc-length resampling of the path
    window_m: PosFloat = 0.02            # chord length either side of a point for its turning angle
    min_separation_m: NonNegFloat = 0.03    # from each other and from the segment's keyframes


class ClearanceOffsetConfig(Strict):
    enabled: bool = True
    offset_m: NonNegFloat = 0.008
    min_height_m: NonNegFloat = 0.01
    table_height_m: FiniteFloat = 0.0       # table top in world z (our scenes put it at 0)


class CleaningConfig(Strict):
    motion_saliency: MotionSaliencyConfig = MotionSaliencyConfig()
    ik_retreat: IKRetreatConfig = IKRetreatConfig()
    via_points: ViaPointConfig = ViaPointConfig()
    curvature_peaks: CurvaturePeakConfig = CurvaturePeakConfig()
    clearance_offset: ClearanceOffsetConfig = ClearanceOffsetConfig()


class ReplayConfig(Strict):
    strategy: Literal["conventional", "optimized"] = "optimized"
    demo_aug_every: PosInt = 10          # N: every N-th frame becomes a demo-augmentation sample
    clean: bool = True                # apply the cleaning remedies (each also switchable below)
    cleaning: CleaningConfig = CleaningConfig()
    max_points: PosInt = 8192            # points kept per sample after cropping (random subset, seeded)
    seed: NonNegInt = 0               # point subsets and sampler streams
    chunk_size: PosInt = 256             # observations per chunk file
    xyz_encoding: Literal["int16", "float16"] = "int16"   # int16: quantised over the scene bounds (~14 um)
    # How observations are stored. per_camera_images: for every stored observation and every camera the RGB
    # image uint8 [3,H,W] and the world-xyz point-cloud image float32 [3,H,W] (uncropped), plus low-dim state,
    # uncompressed (YARR's UniformReplayBuffer, PerAct / RVT-2: what the paper's 411 GB measures); compact: the
    # fused cloud cropped to the scene bounds and subsampled, int16/uint8. auto: per_camera_images for the
    # conventional strategy, compact for the optimized one. Readers return the same sample dict for both.
    observation_layout: Literal["auto", "per_camera_images", "compact"] = "auto"
    # Physics checkers for the IK-retreat and via-point remedies when build_replay gets none: "sim" rebuilds
    # each episode's PyBullet scene with the sim section's options (tgm.sim.checks.scene_checkers), so full runs
    # all five remedies; "none" skips those two remedies (the replay manifest reports each remedy's seconds)
    checkers: Literal["none", "sim"] = "sim"


class RenderConfig(Strict):
    # stage 1: the 0.9 m scene cube over 48 px (19 mm pixels; stage 2 refines); chosen for CPU training speed
    # (docs/decisions.md)
    image_size: Annotated[int, Field(ge=8, le=1024, strict=True)] = 48
    stage2_image_size: Annotated[int, Field(ge=8, le=1024, strict=True)] = 32       # 0.2 m over 32 px = 6 mm pixels (docs/decisions.md)
    stage2_crop_m: PosFloat = 0.2        # side of the zoomed cube around the stage-1 point
    # training: the stage-2 crop is centred on the target plus uniform noise of this size (per axis). 6 cm: crops
    # that often hold a neighbouring object, so stage 2 learns which one the instruction names (docs/decisions.md)
    stage2_noise_m: NonNegFloat = 0.06
    heatmap_sigma_px: PosFloat = 1.5     # Gaussian target width, in pixels of each stage's views
    # back-projection's score of a voxel from its three views: "sum" of their probabilities (RVT's), or
    # "product" (the sum of log-probabilities: a voxel scores high only where every view agrees). Inference
    # only: the loss is per view either way (docs/decisions.md)
    view_fusion: Literal["sum", "product"] = "sum"


class ModelConfig(Strict):
    render: RenderConfig = RenderConfig()
    color_stream: Literal["invert", "depth", "none"] = "invert"   # second stream: CIB, depth branch, or none
    # where the two colour streams meet. "all_scales" (the paper's design, Sec. III-B): each stream (the view and
    # its inverse, or its depth for depth_branch) passes through the whole shared encoder and a fusion module
    # (concat + 1x1 conv per scale) combines the encoded features before the transformer and the decoder's skips;
    # twice the encoder's cost. "stem": only the shared first block runs per stream, the rest once on the fused
    # map (close to early fusion; cheaper). The cost of each: docs/decisions.md
    stream_fusion: Literal["all_scales", "stem"] = "all_scales"
    coarse_to_fine: bool = True
    vision_encoder: Literal["scratch", "sam2"] = "scratch"
    sam2_checkpoint: str | None = None
    text_encoder: Literal["minilm", "clip"] = "minilm"
    clip_checkpoint: str | None = None
    clip_model: str = "ViT-B-32"
    sam2_config: str = "configs/sam2.1/sam2.1_hiera_t.yaml"
    text_dim: PosInt = 384               # the text encoder's feature size (checked in training): 384 MiniLM, 512 CLIP B-32
    language_tokens: PosInt = 4          # the pooled instruction embedding is projected to this many transformer tokens
    # per-token features of the instruction (the text encoder's word pieces, truncated to this many) as further
    # language tokens of the transformer and an attention-pooled FiLM condition (RVT feeds CLIP's tokens); 0: the
    # pooled sentence embedding only (it barely tells "top drawer" from "bottom drawer": docs/decisions.md)
    text_tokens: NonNegInt = 24
    # encoder widths per scale (strides stem_stride * 1, 2, 4); the transformer runs on the last width. Small
    # for CPU training speed (docs/decisions.md)
    widths: Annotated[list[PosInt], Field(min_length=1, max_length=8)] = [16, 32, 64]
    # stride of the scratch encoder's first block (SAM2: always 1): 2 runs no convolution at full view
    # resolution (the heatmap is pixel-shuffled back to it), for CPU training speed (docs/decisions.md).
    # The lowest feature map is image_size / (stem_stride * 2^(len(widths) - 1)): 6x6 tokens per view at 48 px
    stem_stride: Literal[1, 2] = 2
    transformer_layers: NonNegInt = 2
    transformer_heads: PosInt = 4
    # low-dim state input (RVT / RVT-2's proprioception), added to the language conditioning (FiLM) and to the
    # language tokens: "gripper" = gripper open; "gripper_step" also the keyframe step (one-hot), which breaks
    # closed-loop retries (docs/decisions.md); "none" = point cloud and language only
    proprio: Literal["none", "gripper", "gripper_step"] = "gripper"
    # the robot's own points in the views: "keep" (RVT's) or "drop" (left out in training and at inference by the
    # label mask's MASK_ROBOT bit, so no target is read off the gripper's place; its state stays in the proprio)
    robot_points: Literal["keep", "drop"] = "keep"
    # rotation/gripper/collision head: features of a patch x patch pixel window around the location in each view
    action_patch: PosInt = 1
    # rotation targets: a wrapped Gaussian of this width (in 5-degree bins) around the true bin; 0 = one-hot
    # (docs/decisions.md)
    rotation_sigma_bins: NonNegFloat = 1.5
    # colour grounding: this many colours read from the instruction's tokens (attention pools -> RGB), each a
    # per-pixel match map of the rendered views added to every encoder scale; 0 = off, with the loss at 0 and the
    # teacher off (the recipe: docs/decisions.md "Teacher-forced colour grounding")
    color_grounding: NonNegInt = 2
    # weight of a loss that teaches the first colour read to match the named object's points (the replay's
    # semantic mask, where a task names an object by colour); 0 = the grounding learns from the action loss alone
    color_grounding_loss: NonNegFloat = 1.0
    # diagnostic, privileged: the grounding's first map is the named object's mask from the simulator's labels, in
    # training and at evaluation, so the cup choice is given and what remains is measured (docs/decisions.md)
    color_grounding_oracle: bool = False
    # teacher forcing of the first map: in training the named object's mask where a sample has one, otherwise (and
    # at inference) the first colour read's match thresholded at 0.5; needs the grounding loss to learn the read
    color_grounding_teacher: bool = True


    @model_validator(mode="after")
    def _consistent(self):
        if self.widths[-1] % self.transformer_heads:
            raise ValueError(f"the transformer width widths[-1] = {self.widths[-1]} must be a multiple of "
                             f"transformer_heads = {self.transformer_heads}")
        off = "; model.color_grounding=0 turns the grounding off with model.color_grounding_loss=0 and " \
              "model.color_grounding_teacher=false"
        if self.color_grounding_loss and not self.color_grounding:
            raise ValueError("model.color_grounding_loss needs model.color_grounding >= 1 (the colours it "
                             "teaches)" + off)
        if self.color_grounding_oracle and not self.color_grounding:
            raise ValueError("model.color_grounding_oracle needs model.color_grounding >= 1 (the map it replaces)")
        if self.color_grounding_teacher and not self.color_grounding_loss:
            raise ValueError("model.color_grounding_teacher needs model.color_grounding_loss > 0 (the read it "
                             "thresholds at inference)" + off)
        return self


class MixupConfig(Strict):
    # intra / cross 0.2 / 0.2, each drawn independently per sample (tgm.augment.mixup.task_guided_mixup), in every
    # preset; below a public re-implementation's 0.4 / 0.5: heavier mixing slowed learning at CPU budgets
    # (docs/decisions.md)
    intra_task: bool = True
    intra_task_prob: Fraction = 0.2
    cross_task: bool = True
    cross_task_prob: Fraction = 0.2
    cross_task_m: PosInt = 2


class AugmentConfig(Strict):
    se3: bool = True
    translation_frac: Fraction = 0.125
    yaw_deg: Annotated[float, Field(ge=0, le=180, allow_inf_nan=False)] = 45.0
    mixup: MixupConfig = MixupConfig()
    # the object the instruction names by colour recoloured, and the instruction renamed, with this probability
    # per sample (tgm.augment.color_swap; a recipe choice every variant shares: docs/decisions.md)
    color_swap_prob: Fraction = 0.0
    # a same-task scene naming another colour added, without targets, to placing samples (tgm.augment.color_swap)
    color_distractor_prob: Fraction = 0.0
    # an episode's first observation: the robot's points moved up to this far in x and y (tgm.augment.start_pose;
    # 0: off), so a first target is not read off the rest pose's gripper
    start_jitter_m: Annotated[float, Field(ge=0, le=0.5, allow_inf_nan=False)] = 0.0


class TrainConfig(Strict):
    steps: PosInt = 2000
    batch_size: PosInt = 8
    lr: Annotated[float, Field(gt=0, le=10, allow_inf_nan=False)] = 1e-3
    weight_decay: NonNegFloat = 1e-4
    optimizer: Literal["adamw", "lamb"] = "adamw"
    warmup_steps: NonNegInt = 100
    grad_clip: PosFloat = 1.0
    checkpoint_every: PosInt = 250
    success_check_every: NonNegInt = 0      # 0: no in-training closed-loop checks
    success_check_episodes: PosInt = 2
    success_check_max_actions: PosInt | None = None   # actions per check episode; None: eval.max_actions
    # > 0: the saved policy is an exponential moving average of the weights with this decay per step (0: the
    # last weights). Checkpointed with the weights, so a resumed run ends the same.
    ema_decay: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = 0.0
    # tasks drawn equally often, a training choice every variant honours alike: optimized replays in the keyframe /
    # demo-aug alternation (tgm.data.sampling.TaskBalancedSampler: "pool" = within each pool, "task" = over all
    # draws), the conventional baseline's single pool task-uniformly as RVT-2 trains (TaskUniformSampler; "pool"
    # and "task" coincide there); "none" = uniform over each pool's samples (docs/decisions.md)
    task_balance: Literal["none", "pool", "task"] = "pool"
    # cyclic alternation of optimized replays: keyframe batches, then demo-aug batches, per cycle (sampler only:
    # the replay is the same whatever they are); 2:1 (docs/decisions.md)
    keyframe_period: PosInt = 2
    demo_aug_period: PosInt = 1
    seed: NonNegInt = 0
    # the training seeds a study trains every variant on (scale: a preset's choice; --train-seeds overrides);
    # None: [seed]. Each policy's own config has seed = its seed and seeds = None
    seeds: Annotated[list[NonNegInt], Field(min_length=1)] | None = None
    threads: PosInt = 1
    device: Annotated[str, Field(pattern=r"^(auto|cpu|mps|cuda(:[0-9]+)?)$")] = "auto"
    # data-parallel ranks (DistributedDataParallel, tgm.train.distributed): the stage spawns them (or runs under
    # torchrun); batch_size is the global batch, split evenly over the ranks
    devices: PosInt = 1
    # DataLoader worker processes for mixup, SE(3) and collate (0: in the training process, the CPU default:
    # faster on a 2-core machine, docs/decisions.md); any count gives the same weights
    workers: NonNegInt = 0


class EvalConfig(Strict):
    suites: Annotated[list[Literal["rlbench", "colosseum"]], Field(min_length=1)] = ["rlbench", "colosseum"]
    episodes: PosInt = 25
    # episodes per task and setting of the COLOSSEUM-style suite; None: ``episodes``. Fewer lets a small budget
    # spend its episodes on the RLBench-style figure, which Table I reports per task
    colosseum_episodes: PosInt | None = None
    repeats: PosInt = 4
    perturbations: Annotated[list[SafeName], Field(min_length=1)] = ["all_factors"]
    workers: PosInt = 2
    max_actions: PosInt = 25
    tasks: Annotated[list[SafeName], Field(min_length=1)] | None = None    # None: the demo tasks (cfg.demos.tasks)
    # render cameras for every observation: auto = only when the policy reads observations (not the oracle)
    render: Literal["auto", "always", "never"] = "auto"
    strip_episodes: list[str] = []    # PNG strips of these episodes: "E", "TASK:E", "TASK:SETTING:E", ...
    retries: NonNegInt = 1                  # an episode that crashes is retried this often, then recorded as sim_crash
    # wall-clock limit of one episode, seconds; None: 30 s per allowed action (max_actions) plus a minute. An
    # episode past it is killed with its worker process and recorded as sim_hang (never dropped)
    episode_timeout_s: PosFloat | None = None
    # worker processes: forkserver forks them from a server that imported torch and the simulator once
    start_method: Literal["spawn", "forkserver"] = "forkserver"


class TrackingConfig(Strict):
    uri: str | None = None            # None: sqlite store under the project folder
    experiment: SafeName = "tgm"


class ExperimentConfig(Strict):
    preset: SafeName = "quick"
    variant: SafeName = "full"
    sim: SimConfig = SimConfig()
    demos: DemoConfig = DemoConfig()
    replay: ReplayConfig = ReplayConfig()
    model: ModelConfig = ModelConfig()
    augment: AugmentConfig = AugmentConfig()
    train: TrainConfig = TrainConfig()
    eval: EvalConfig = EvalConfig()
    tracking: TrackingConfig = TrackingConfig()


def policy_config(cfg: ExperimentConfig, seed: int | None = None) -> ExperimentConfig:
    """The config one policy trains with: ``train.seed`` = ``seed`` (default: its own) and no study seed list,
    so a policy's content key is the same whichever other seeds its study trains (``tgm ablate``, ``tgm train``)."""
    seed = cfg.train.seed if seed is None else int(seed)
    return cfg.model_copy(update={"train": cfg.train.model_copy(update={"seed": seed, "seeds": None})})


def with_remedies(replay: ReplayConfig, names: list[str]) -> ReplayConfig:
    """The replay section with the cleaning remedies ``names`` on and the others off: ``["all"]``, ``["none"]``
    (no cleaning) or remedy names (``CleaningConfig``'s fields); none given: all for the optimized strategy, none
    for the conventional one."""
    remedies = tuple(CleaningConfig.model_fields)
    names = list(names) or (["all"] if replay.strategy == "optimized" else ["none"])
    if names == ["none"]:
        return replay.model_copy(update={"clean": False})
    chosen = set(remedies) if names == ["all"] else set(names)
    unknown = chosen - set(remedies)
    if unknown:
        raise ConfigError(f"unknown remedy {sorted(unknown)}; valid: all, none, {', '.join(remedies)}")
    cleaning = replay.cleaning.model_copy(update={
        r: getattr(replay.cleaning, r).model_copy(update={"enabled": r in chosen}) for r in remedies})
    return replay.model_copy(update={"clean": True, "cleaning": cleaning})


def deep_merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def _read_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"cannot parse {path}: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping at top level")
    return data


def parse_override(text: str) -> dict:
    """``train.steps=500`` -> ``{"train": {"steps": 500}}``; the value is parsed as YAML."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    key, value = text.split("=", 1)
    parts = key.strip().split(".")
    if not all(parts):
        raise ConfigError(f"override {text!r} must look like section.key=value")
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError as e:
        problem = str(getattr(e, "problem", None) or e).splitlines()[0]
        raise ConfigError(f"override {key.strip()}: cannot parse the value {value!r} as YAML ({problem})") from None
    node: dict = {}
    cur = node
    for p in parts[:-1]:
        cur[p] = {}
        cur = cur[p]
    cur[parts[-1]] = parsed
    return node


def _format_validation_error(e: ValidationError) -> str:
    lines = []
    for err in e.errors():
        loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
        got = err.get("input")
        shown = "" if isinstance(got, (dict, BaseModel)) or len(repr(got)) > 80 else f" (got {got!r})"
        lines.append(f"{loc}: {err['msg']}{shown}")
    return "invalid configuration:\n  " + "\n  ".join(lines)


def load_config(preset: str = "quick", variant: str = "full", overrides: list[str] | dict | None = None,
                ablations_dir: Path | None = None) -> ExperimentConfig:
    root = Path(ablations_dir) if ablations_dir else ABLATIONS_DIR
    check_name(preset, "preset")
    check_name(variant, "variant")
    preset_path = root / "presets" / f"{preset}.yaml"
    variant_path = root / "variants" / f"{variant}.yaml"
    if not preset_path.exists():
        valid = sorted(p.stem for p in (root / "presets").glob("*.yaml"))
        raise ConfigError(f"unknown preset {preset!r}; valid presets: {valid}")
    if not variant_path.exists():
        valid = sorted(p.stem for p in (root / "variants").glob("*.yaml"))
        raise ConfigError(f"unknown variant {variant!r}; valid variants: {valid}")
    data = deep_merge(_preset_data(root, preset), _read_yaml(variant_path))
    if isinstance(overrides, dict):
        data = deep_merge(data, overrides)
    else:
        for o in overrides or []:
            data = deep_merge(data, parse_override(o))
    data["preset"], data["variant"] = preset, variant
    return validate_config(data)


def _preset_data(root: Path, preset: str, seen: tuple[str, ...] = ()) -> dict:
    """A preset's mapping, over the preset it ``extends:`` (if any), at any depth."""
    if preset in seen:
        raise ConfigError(f"presets extend each other in a cycle: {' -> '.join((*seen, preset))}")
    path = root / "presets" / f"{preset}.yaml"
    if not path.exists():
        raise ConfigError(f"preset {seen[-1]!r} extends {preset!r}, which is no preset")
    data = _read_yaml(path)
    base = data.pop("extends", None)
    if base is None:
        return data
    return deep_merge(_preset_data(root, check_name(base, "extends"), (*seen, preset)), data)


def validate_config(data: dict) -> ExperimentConfig:
    try:
        return ExperimentConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(_format_validation_error(e)) from None

