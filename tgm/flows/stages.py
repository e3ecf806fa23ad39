"""One flow per stage, for running a stage alone under Prefect (the ablation flow chains the same tasks)."""

from __future__ import annotations

from pathlib import Path

from tgm.flows.common import (
    content_key,
    project_home,
    stage_dir,
    text_cache_path,
    use_embedded_prefect,
)

use_embedded_prefect()

from prefect import flow  # noqa: E402

from tgm.flows.tasks import demos_task, evaluate_task, replay_task, train_task  # noqa: E402


def _cfg(preset: str, variant: str = "full", overrides=None):
    from tgm.config import load_config

    return load_config(preset, variant, overrides or [])


@flow(name="demos")
def demos(preset: str = "quick", out_dir: str | None = None, overrides: list[str] | None = None) -> dict:
    cj = _cfg(preset, overrides=overrides).model_dump(mode="json")
    key = content_key("demos", demos=cj["demos"], sim=cj["sim"])
    out = out_dir or str(stage_dir(project_home() / "work", "demos", preset, key))
    return demos_task(key, {"demos": cj["demos"], "sim": cj["sim"]}, out)


@flow(name="replay")
def replay(demos_dir: str, strategy: str = "optimized", preset: str = "quick", out_dir: str | None = None) -> dict:
    from tgm.data.episodes import EpisodeStore

    rc = _cfg(preset, overrides=[f"replay.strategy={strategy}"]).replay.model_dump(mode="json")
    key = content_key("replay", replay=rc, demos=EpisodeStore(demos_dir).content_hash())
    out = out_dir or str(stage_dir(project_home() / "work", "replay", strategy, key))
    return replay_task(key, rc, demos_dir, out)


@flow(name="train")
def train(replay_dir: str, variant: str = "full", preset: str = "quick", out_dir: str | None = None,
          overrides: list[str] | None = None) -> dict:
    from tgm.core.io import read_manifest

    cj = _cfg(preset, variant, overrides).model_dump(mode="json")
    key = content_key("train", config={k: cj[k] for k in ("model", "augment", "train", "replay", "sim")},
                      replay=(read_manifest(replay_dir) or {}).get("content_hash"))
    out = out_dir or str(stage_dir(project_home() / "work", "train", variant, key))
    return train_task(key, cj, replay_dir, out, text_cache=str(text_cache_path(project_home() / "work")))


@flow(name="evaluate")
def evaluate(policy_dir: str, suite: str = "rlbench", preset: str = "quick", out_dir: str | None = None,
             workers: int = 2, overrides: list[str] | None = None) -> dict:
    cj = _cfg(preset, overrides=overrides).model_dump(mode="json")
    key = content_key("evaluate", eval=cj["eval"], sim=cj["sim"], suite=suite, policy=str(Path(policy_dir).resolve()))
    out = out_dir or str(stage_dir(project_home() / "work", "evaluate", suite, key))
    return evaluate_task(key, cj, policy_dir, suite, out, workers)
