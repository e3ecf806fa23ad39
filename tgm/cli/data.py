"""`tgm demos` and `tgm replay`: generate, verify, show and export expert demonstrations; build and compare
replay buffers (Sec. III-A)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from tgm.cli.common import (
    Checkers,
    ExportFormat,
    Layout,
    Preset,
    Strategy,
    _fail,
    _names,
    _print_json,
    _split,
    _task_names,
)

demos_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Generate, verify and look at expert demonstrations.")
replay_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Build and compare replay buffers (Sec. III-A).")


@demos_app.command("generate")
def demos_generate(
    out: Path = typer.Option(..., "--out", help="demo store folder"),
    preset: Optional[Preset] = typer.Option(None, "--preset", help="take tasks/episodes/seed/workers from a preset "
                                            "(default: smoke's)"),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks", help="task names (repeat or comma-separate)",
                                              autocompletion=_names(_task_names)),
    episodes: Optional[int] = typer.Option(None, "--episodes", min=1, help="successful demos per task"),
    seed: Optional[int] = typer.Option(None, "--seed", min=0, help="first training seed"),
    perturbation: Optional[str] = typer.Option(None, "--perturbation", help="COLOSSEUM factor"),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="worker processes (at most the core count)"),
    image_size: Optional[int] = typer.Option(None, "--image-size", help="camera image side in pixels (16-2048)"),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="config override, e.g. demos.name_each=true"),
):
    """Record expert demonstrations (atomic per-episode files + index; reruns skip valid episodes)."""
    from tgm.config import ConfigError, load_config
    from tgm.data.demos import DemoWorkerError, demo_options, generate_demos

    given = {"sim.image_size": image_size, "demos.episodes_per_task": episodes, "demos.workers": workers,
             "demos.seed": seed}   # validated with the config's ranges, before any worker starts
    try:
        cfg = load_config(preset or "smoke", overrides=[*(overrides or []),
                                                        *(f"{k}={v}" for k, v in given.items() if v is not None)])
    except ConfigError as e:
        _fail(str(e))
    d = cfg.demos
    opts = {**demo_options(d, cfg.sim), "workers": d.workers, "seed": d.seed}
    try:
        manifest = generate_demos(_split(tasks) or d.tasks, d.episodes_per_task, out, perturbation=perturbation,
                                  **opts)
    except (ValueError, DemoWorkerError) as e:
        _fail(str(e))
    _print_json(manifest)
    if manifest["incomplete"]:
        _fail(f"some tasks have fewer than {d.episodes_per_task} successful demos: {manifest['incomplete']}", 1)


@demos_app.command("verify")
def demos_verify(store: Path = typer.Argument(..., help="demo store folder")):
    """Find truncated or corrupt episode files and name them (exit 1 when any)."""
    from tgm.data.episodes import EpisodeStore

    if not store.exists():
        _fail(f"no such demo store: {store}")
    problems = EpisodeStore(store).verify()
    n = len(list(store.glob("*.npz")))
    _print_json({"store": str(store), "files": n, "problems": problems})
    if problems:
        raise typer.Exit(1)


@demos_app.command("show")
def demos_show(store: Path = typer.Argument(..., help="demo store folder"),
               episode: int = typer.Option(0, "--episode", "-e", help="index of the episode in the store"),
               out: Optional[Path] = typer.Option(None, "--out", help="PNG path")):
    """Write a PNG sheet of the four cameras at each keyframe of episode I (index order)."""
    from tgm.data.episodes import CorruptEpisodeError, EpisodeStore
    from tgm.data.visualize import keyframe_sheet

    st = EpisodeStore(store)
    entries = st.entries()
    if not entries:
        _fail(f"no episodes in {store}")
    if not 0 <= episode < len(entries):
        _fail(f"episode index {episode} out of range: the store has {len(entries)} episodes")
    try:
        ep = st.load(entries[episode])
    except CorruptEpisodeError as e:
        _fail(str(e))
    path = out or store / f"sheet_{Path(entries[episode]['file']).stem}.png"
    keyframe_sheet(ep, path)
    typer.echo(str(path))


@demos_app.command("export")
def demos_export(store: Path = typer.Argument(..., help="demo store folder"),
                 fmt: ExportFormat = typer.Option(..., "--format", help="lerobot (a LeRobotDataset folder, LeRobot 0.4.x) | "
                                         "robomimic (one HDF5 file)"),
                 out: Path = typer.Option(..., "--out", help="dataset folder (lerobot) or .hdf5 file (robomimic)")):
    """Export the successful demos for LeRobot or robomimic: every frame's cameras, depth and state, the next
    keyframe's action, a keyframe flag and the instruction."""
    from tgm.data.export import ExportError, export_demos

    if not store.exists():
        _fail(f"no such demo store: {store}")
    try:
        _print_json(export_demos(store, out, fmt))
    except ExportError as e:
        _fail(str(e))


@replay_app.command("build")
def replay_build(
    demos: Path = typer.Option(..., "--demos", help="demo store folder"),
    out: Path = typer.Option(..., "--out", help="replay folder to write"),
    strategy: Strategy = typer.Option("optimized", "--strategy", help="conventional (every frame) or optimized "
                                      "(keyframe-aware sampling, Sec. III-A)"),
    clean: Optional[List[str]] = typer.Option(
        None, "--clean", help="cleaning remedies to apply: all, none, or names (motion_saliency, ik_retreat, "
        "via_points, curvature_peaks, clearance_offset); default: all for optimized, none for conventional"),
    preset: Preset = typer.Option("quick", "--preset", help="size of the study: smoke (minutes), quick, standard, "
                                  "paper (the paper's schedule)"),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="config override, e.g. replay.demo_aug_every=5"),
    checkers: Optional[Checkers] = typer.Option(None, "--checkers", help="physics checkers for the IK-retreat and "
                                           "via-point remedies: sim (rebuild each episode's PyBullet scene) or "
                                           "none; default: the config's replay.checkers"),
    layout: Optional[Layout] = typer.Option(None, "--layout", help="observation layout (default: the config's, "
                                            "auto)"),
):
    """Build a replay from demos and print its JSON summary (bytes, counts per kind/task, temporal histogram)."""
    from tgm.config import ConfigError, load_config, with_remedies
    from tgm.data.episodes import CorruptEpisodeError
    from tgm.data.replay.build import ReplayBuildError, build_replay, replay_summary

    extra = [f"replay.checkers={checkers}"] if checkers else []
    extra += [f"replay.observation_layout={layout}"] if layout else []
    try:
        full = load_config(preset, "full", [f"replay.strategy={strategy}", *extra, *(overrides or [])])
        cfg = with_remedies(full.replay, _split(clean))
    except ConfigError as e:
        _fail(str(e))
    from tgm.sim.env import env_options

    try:
        manifest = build_replay(demos, cfg, out, sim_options=env_options(full.sim))
    except (ReplayBuildError, CorruptEpisodeError) as e:
        _fail(str(e))
    _print_json(replay_summary(manifest))


@replay_app.command("compare")
def replay_compare(a: Path = typer.Argument(..., help="first replay folder"),
                   b: Path = typer.Argument(..., help="second replay folder"),
                   png: Optional[Path] = typer.Option(None, "--png", help="histogram PNG (default: beside B)")):
    """Print a comparison table of two replays and write a PNG of their temporal histograms."""
    from tgm.data.replay.build import ReplayBuildError
    from tgm.data.replay.compare import compare_replays

    for p in (a, b):
        if not (p / "manifest.json").exists():
            _fail(f"{p} is not a replay folder (no manifest.json)")
    try:
        res = compare_replays(a, b, png or b / "temporal_histograms.png")
    except ReplayBuildError as e:
        _fail(str(e))
    typer.echo(res["table"])
    typer.echo(f"histograms: {res['png']}")
