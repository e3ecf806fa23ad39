"""The stage calls of a study, planned by pure functions of the configs and the finished inputs (a stage's key
reads its inputs' manifests, so each layer is planned when the one before it has finished):

    demos ──► replay[one per distinct replay config] ──► train[variant x seed] ──► evaluate[.. x suite x split]

Names: a folder is ``<stage>/<name>-<key>``; an MLflow run label is ``<stage>/<name>[/<suite>][/seed<k>]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from tgm.config import ExperimentConfig, policy_config
from tgm.core.stage import Stage
from tgm.data.stage import DEMOS, REPLAY
from tgm.evaluate.stage import EVALUATE
from tgm.sim.tasks import DARK_OBJECTS, task_tags
from tgm.train.stage import TRAIN
from tgm_flows.common import cores, stage_dir, text_cache_path
from tgm_reports.tables import CIB_VARIANTS


@dataclass(frozen=True)
class StageCall:
    """One stage instance: what runs (``stage``, ``cfg_json``, ``inputs``, ``options``), where (``out``, named by
    ``key``) and how MLflow names it (``label``)."""
    stage: Stage
    label: str
    cfg_json: dict
    inputs: dict[str, str]
    key: str
    out: Path
    options: dict = field(default_factory=dict)
    variant: str | None = None   # a replay's: the variant a second replay of its strategy was built for
    seed: int = 0

    def run_here(self, wait_s: float = 0.0) -> tuple[dict, str]:
        """(manifest, "cached" | "ran"): the call run in this process, unless its folder is finished already
        (one writer at a time: another is waited for up to ``wait_s``, then refused)."""
        from tgm.config import validate_config

        def make() -> dict:
            return self.stage.run(validate_config(self.cfg_json), self.inputs, self.out, self.key, **self.options)

        return self.stage.obtain(self.out, self.key, make, wait_s=wait_s)


def seed_suffix(seed: int, sep: str = "/seed") -> str:
    """Names of the first training seed's stages stay as with one seed; later seeds add ``/seed<k>``."""
    return "" if seed == 0 else f"{sep}{seed}"


def stage_key(stage: Stage, cfg: ExperimentConfig | dict, inputs: dict, **options) -> tuple[dict, dict, str]:
    """(config JSON, inputs as strings, content key) of ``stage`` on ``cfg`` and ``inputs``."""
    cfg_json = cfg.model_dump(mode="json") if isinstance(cfg, ExperimentConfig) else cfg
    inputs = {n: str(p) for n, p in inputs.items()}
    return cfg_json, inputs, stage.key(cfg_json, inputs, **{p: options[p] for p in stage.params if p in options})


def stage_call(stage: Stage, label: str, name: str, cfg: ExperimentConfig | dict, inputs: dict, work: Path,
               variant: str | None = None, seed: int = 0, **options) -> StageCall:
    """The call of ``stage`` on ``cfg`` and ``inputs`` in its content-keyed folder ``<work>/<stage>/<name>-<key>``."""
    cfg_json, inputs, key = stage_key(stage, cfg, inputs, **options)
    return StageCall(stage, label, cfg_json, inputs, key, stage_dir(work, stage.name, name, key), options, variant,
                     seed)


def demos_call(cfgs: dict[str, ExperimentConfig], preset: str, work: Path) -> StageCall:
    """One demo set for every variant (the variants differ in no demos key)."""
    return stage_call(DEMOS, "demos", preset, next(iter(cfgs.values())), {}, work)


def replay_calls(cfgs: dict[str, ExperimentConfig], demos_dir: Path, work: Path) -> dict[str, StageCall]:
    """{variant: its replay's call}, one call per distinct replay configuration: the first of a strategy is named
    by the strategy, another (a wo_<remedy> variant's) by the strategy and that variant."""
    by_key: dict[str, StageCall] = {}
    out = {}
    for v, cfg in cfgs.items():
        cfg_json, inputs, key = stage_key(REPLAY, cfg, {"demos": demos_dir})
        if key not in by_key:
            strategy = cfg.replay.strategy
            first = all(c.label != f"replay/{strategy}" for c in by_key.values())
            name = strategy if first else f"{strategy}-{v}"
            by_key[key] = StageCall(REPLAY, f"replay/{name}", cfg_json, inputs, key,
                                    stage_dir(work, REPLAY.name, name, key), {}, None if first else v)
        out[v] = by_key[key]
    return out


def train_calls(cfgs: dict[str, ExperimentConfig], seeds: list[int], replay_dirs: dict[str, Path],
                work: Path) -> dict[tuple[str, int], StageCall]:
    """Every variant on every training seed (``policy_config``: the seed list is not in a policy's key)."""
    text_cache = str(text_cache_path(work))
    return {(v, seed): stage_call(TRAIN, f"train/{v}" + seed_suffix(seed), v + seed_suffix(seed, "-s"),
                                  policy_config(cfg, seed), {"replay": replay_dirs[v]}, work, variant=v, seed=seed,
                                  text_cache=text_cache)
            for v, cfg in cfgs.items() for seed in seeds}


def train_call(cfg: ExperimentConfig, replay_dir: Path, work: Path, out: Path | None = None) -> StageCall:
    """One policy's training (``tgm train``): the folder ``tgm ablate`` uses for it, or ``out``."""
    call = stage_call(TRAIN, f"train/{cfg.variant}" + seed_suffix(cfg.train.seed), cfg.variant +
                      seed_suffix(cfg.train.seed, "-s"), policy_config(cfg), {"replay": replay_dir}, work,
                      variant=cfg.variant, seed=cfg.train.seed, text_cache=str(text_cache_path(work)))
    return call if out is None else replace(call, out=Path(out))


def eval_workers(n_policies: int) -> int:
    """Simulator workers per evaluation: the cores the training pool leaves each policy."""
    return max(1, cores() // max(1, min(n_policies, cores())))


def eval_call(train: StageCall, suite: str, workers: int, work: Path, split: str = "test",
              tasks: list[str] | None = None) -> StageCall:
    """The evaluation of ``train``'s policy on ``suite`` (``split``: the seed range; ``tasks``: a subset)."""
    variant, seed = train.variant, train.seed
    label = f"evaluate/{variant}/{suite}" + ("" if split == "test" else f"/{split}") + seed_suffix(seed)
    name = f"{variant}{seed_suffix(seed, '-s')}-{suite}" + ("" if split == "test" else f"-{split}")
    return stage_call(EVALUATE, label, name, train.cfg_json, {"policy": train.out}, work, variant=variant,
                      seed=seed, suite=suite, split=split, tasks=tasks, workers=workers)


def suites_in_order(cfg: ExperimentConfig) -> list[str]:
    """The suites a policy is evaluated on, the long COLOSSEUM one first: the pool runs tasks in submission
    order, and a short one left for last keeps the final minutes from running on one core."""
    return sorted(cfg.eval.suites, key=lambda s: s != "colosseum")


def train_split_tasks(variant: str, tasks) -> list[str]:
    """The tasks (of ``tasks``) on which ``variant`` is also evaluated on its training seeds for Table III (its
    dark-object tasks); empty when Table III has no such cell."""
    return [t for t in tasks if DARK_OBJECTS in task_tags(t)] if variant in CIB_VARIANTS else []
