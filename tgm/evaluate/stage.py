"""The evaluation stage (the stage contract of ``tgm.core.stage``)."""

from __future__ import annotations

from pathlib import Path

from tgm.core.stage import Stage


def run_evaluate(cfg, inputs: dict[str, Path], out: Path, suite: str = "rlbench", split: str = "test",
                 tasks: list[str] | None = None, workers: int | None = None, progress: bool = True) -> dict:
    """Closed-loop evaluation of the policy trained in ``inputs["policy"]`` on ``suite``'s episodes of ``split``."""
    from tgm.core.io import read_manifest
    from tgm.evaluate.suites import evaluate_from_config

    folder = Path(inputs["policy"])
    policy = folder / "policy" if (folder / "policy").is_dir() else folder   # a training folder or a policy
    kw = {} if workers is None else {"workers": workers}
    summary = evaluate_from_config(str(policy), cfg, suite, out, tasks=tasks, progress=progress, split=split,
                                   train_first_seed=cfg.demos.seed, **kw)
    return {**(read_manifest(out) or {}), "summary": summary, "complete": True}


EVALUATE = Stage("evaluate", run_evaluate, sections=("demos", "eval", "sim"), params=("suite", "split", "tasks"))
