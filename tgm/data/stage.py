"""The demos and replay stages (the stage contract of ``tgm.core.stage``)."""

from __future__ import annotations

from pathlib import Path

from tgm.core.stage import Stage


def run_demos(cfg, inputs: dict[str, Path], out: Path, progress: bool = True) -> dict:
    """Expert demos of ``cfg.demos`` rendered with ``cfg.sim``; fails when an expert cannot make its quota."""
    from tgm.data.demos import demo_options, generate_demos

    m = generate_demos(cfg.demos.tasks, cfg.demos.episodes_per_task, out, progress=progress,
                       **demo_options(cfg.demos, cfg.sim))
    if m["incomplete"]:
        raise RuntimeError(f"demos incomplete (expert failures): {m['incomplete']}")
    return m


def run_replay(cfg, inputs: dict[str, Path], out: Path, progress: bool = True) -> dict:
    """The replay of ``cfg.replay`` (its sampling strategy and cleaning) built from ``inputs["demos"]``; the
    simulator's checkers (``replay.checkers: sim``) rebuild each episode's scene with ``cfg.sim``'s options."""
    from tgm.data.replay.build import build_replay
    from tgm.sim.env import env_options

    return build_replay(inputs["demos"], cfg.replay, out, sim_options=env_options(cfg.sim))


DEMOS = Stage("demos", run_demos, sections=("demos", "sim"))
# sim: the IK-retreat and via-point checkers rebuild the demos' scenes with the sim section's options
REPLAY = Stage("replay", run_replay, sections=("replay", "sim"))
