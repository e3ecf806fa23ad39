"""One flow per stage, for running a stage alone under Prefect. They compute the same keys and folders as the
ablation flow (``tgm.core.stage``), so each reuses what the other made."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from tgm.core.io import state_dir
from tgm_flows.common import text_cache_path, use_embedded_prefect
from tgm_flows.plan import stage_call

use_embedded_prefect()

from prefect import flow  # noqa: E402

from tgm.data.stage import DEMOS, REPLAY  # noqa: E402
from tgm.evaluate.stage import EVALUATE  # noqa: E402
from tgm_flows.tasks import submit_call  # noqa: E402
from tgm.train.stage import TRAIN  # noqa: E402


def _cfg_json(preset: str, variant: str = "full", overrides=None) -> dict:
    from tgm.config import load_config

    return load_config(preset, variant, overrides or []).model_dump(mode="json")


def _work(work_dir: str | None) -> Path:
    return Path(work_dir) if work_dir else state_dir() / "work"


def run_stage(stage, cfg_json: dict, inputs: dict, name: str, out_dir: str | None = None,
              work_dir: str | None = None, isolate: bool = True, **options) -> tuple[dict, str]:
    """Run one stage (or find it finished) in its content-keyed folder under the work folder, or in ``out_dir``."""
    call = stage_call(stage, f"{stage.name}/{name}", name, cfg_json, inputs, _work(work_dir), **options)
    return submit_call(replace(call, out=Path(out_dir)) if out_dir else call, isolate).result()


@flow(name="demos")
def demos(preset: str = "quick", out_dir: str | None = None, overrides: list[str] | None = None,
          work_dir: str | None = None) -> dict:
    return run_stage(DEMOS, _cfg_json(preset, overrides=overrides), {}, preset, out_dir, work_dir)[0]


@flow(name="replay")
def replay(demos_dir: str, strategy: str = "optimized", preset: str = "quick", out_dir: str | None = None,
           overrides: list[str] | None = None, work_dir: str | None = None) -> dict:
    cfg = _cfg_json(preset, overrides=[*(overrides or []), f"replay.strategy={strategy}"])
    return run_stage(REPLAY, cfg, {"demos": demos_dir}, strategy, out_dir, work_dir)[0]


@flow(name="train")
def train(replay_dir: str, variant: str = "full", preset: str = "quick", out_dir: str | None = None,
          overrides: list[str] | None = None, work_dir: str | None = None) -> dict:
    return run_stage(TRAIN, _cfg_json(preset, variant, overrides), {"replay": replay_dir}, variant, out_dir, work_dir,
                     text_cache=str(text_cache_path(_work(work_dir))))[0]


@flow(name="evaluate")
def evaluate(policy_dir: str, suite: str = "rlbench", variant: str = "full", preset: str = "quick",
             out_dir: str | None = None, overrides: list[str] | None = None, work_dir: str | None = None) -> dict:
    return run_stage(EVALUATE, _cfg_json(preset, variant, overrides), {"policy": policy_dir}, f"{variant}-{suite}",
                     out_dir, work_dir, suite=suite, split="test", tasks=None)[0]
