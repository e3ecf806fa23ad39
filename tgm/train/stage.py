"""The training stage (the stage contract of ``tgm.core.stage``)."""

from __future__ import annotations

from pathlib import Path

from tgm.core.stage import Stage


def run_train(cfg, inputs: dict[str, Path], out: Path, progress: bool = True, text_cache: str | None = None) -> dict:
    """Train ``cfg.variant`` on ``inputs["replay"]``; ``text_cache``: the instruction features a study's variants
    share (the text encoder is frozen)."""
    from tgm.train.loop import train_policy

    return train_policy(cfg, inputs["replay"], out, progress=progress, text_cache=text_cache)


# the in-training closed-loop check reads the sim section
TRAIN = Stage("train", run_train, sections=("model", "augment", "train", "replay", "sim"))
