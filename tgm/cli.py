"""The `tgm` command: tasks, demos, replay, train, eval, report, ablate, ui."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import List, Literal, Optional

import typer

# rich_markup_mode=None: click's plain one-line errors (a bad choice names every valid value on one line that a
# script or grep can read; rich's error box wraps it at the terminal width)
app = typer.Typer(add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False, rich_markup_mode=None,
                  help="TGM-VLA: simulated benchmark, policy, ablations and paper tables.")
demos_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Generate, verify and look at expert demonstrations.")
app.add_typer(demos_app, name="demos")
replay_app = typer.Typer(no_args_is_help=True, rich_markup_mode=None, help="Build and compare replay buffers (Sec. III-A).")
app.add_typer(replay_app, name="replay")


def _names(values):
    """A shell-completion callback offering ``values`` (a function returning names)."""
    def complete(incomplete: str):
        return [v for v in values() if v.startswith(incomplete.split(",")[-1])]
    return complete


def _task_names():
    from tgm.sim.tasks import TASK_NAMES
    return list(TASK_NAMES)


def _variant_names():
    from tgm.config import VARIANTS
    return list(VARIANTS)


def _version(value: bool):
    if value:
        from importlib.metadata import PackageNotFoundError, version

        try:
            v = version("tgm-vla")
        except PackageNotFoundError:
            from tgm import __version__ as v
        typer.echo(f"tgm {v}")
        raise typer.Exit()


@app.callback()
def _main(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="print the version and exit")):
    """TGM-VLA: simulated benchmark, policy, ablations and paper tables."""


# the choices: Literal types, so typer checks them before any work, lists them in --help and completes them
from tgm.config import PRESETS, VARIANTS  # noqa: E402  (constants; tgm.config loads no preset at import)

Preset = Literal[PRESETS]
Variant = Literal[VARIANTS]
Suite = Literal["rlbench", "colosseum"]
Split = Literal["train", "val", "test"]
Strategy = Literal["conventional", "optimized"]
Checkers = Literal["sim", "none"]
Layout = Literal["auto", "per_camera_images", "compact"]
ExportFormat = Literal["lerobot", "robomimic"]
RUNNERS = "local, dask-local, dask://HOST:PORT"


def _runner(value: str) -> str:
    """--runner: local, dask-local or dask://HOST:PORT (a free-form address, so a checked string, not a Literal)."""
    if value in ("local", "dask-local") or (value.startswith(("dask://", "tcp://")) and ":" in value.split("://", 1)[1]):
        return value
    raise typer.BadParameter(f"{value!r} is not one of {RUNNERS}")


TRACKING_HELP = "MLflow tracking URI: a store or an http(s) server (default: the project's SQLite store)"


def _fail(msg: str, code: int = 2):
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _stop_promptly(grace_s: float = 8.0) -> None:
    """SIGTERM or Ctrl-C end this command within ``grace_s`` seconds with all its children: the flow first ends its
    MLflow runs KILLED, then a watchdog kills whatever still runs (stage processes, evaluation workers, Prefect's
    temporary server, which a retrying client would otherwise wait on for minutes) and exits."""
    import os
    import signal
    import threading

    from tgm_flows.common import kill_process_tree, on_interrupt

    def hard_exit(code: int) -> None:
        kill_process_tree(os.getpid(), include_self=False)
        os._exit(code)

    armed: list = []

    def arm(code: int = 143) -> None:
        if not armed:
            armed.append(threading.Timer(grace_s, hard_exit, args=(code,)))
            armed[0].daemon = True
            armed[0].start()

    # outside a flow run, or when Prefect re-delivers the signal after its own handling: end at once
    signal.signal(signal.SIGTERM, lambda signum, frame: hard_exit(128 + signum))
    on_interrupt(arm)


def _split(values: Optional[List[str]]) -> list[str]:
    """Accept both `--tasks a b` style (repeated) and comma lists."""
    out = []
    for v in values or []:
        out.extend(x for x in v.split(",") if x)
    return out


def _print_json(obj) -> None:
    typer.echo(json.dumps(obj, indent=2, sort_keys=True, default=str))


@app.command()
def tasks(as_json: bool = typer.Option(False, "--json", help="machine-readable output")):
    """List the tasks with their variations and example instructions."""
    from tgm.sim.tasks import TASK_NAMES, get_task, paper_source

    rows = []
    for name in TASK_NAMES:
        try:
            t = get_task(name)
        except ModuleNotFoundError:
            rows.append({"task": name, "available": False})
            continue
        rows.append({"task": name, "available": True, "paper": paper_source(name), "variations": t.n_variations,
                     "examples": t.instructions(0)[:3],
                     "unsupported_factors": dict(t.unsupported_factors)})
    if as_json:
        _print_json(rows)
        return
    from rich.console import Console
    from rich.table import Table

    if not sys.stdout.isatty():   # a pipe: one tab-separated line per task, nothing cut (--json for all of it)
        for r in rows:
            ex = r.get("examples") or ["(not available)"]
            typer.echo("\t".join([r["task"], r.get("paper", "-"), str(r.get("variations", "-")), ex[0],
                                  ",".join(r.get("unsupported_factors", {})) or "-"]))
        return
    table = Table(title="tgm tasks")
    width = max(len(r["task"]) for r in rows)
    table.add_column("task", no_wrap=True, min_width=width)   # names are copied and grepped: never cut
    for col in ("paper", "variations", "example instructions (variation 0)", "factors not applicable"):
        table.add_column(col)
    for r in rows:
        if not r["available"]:
            table.add_row(r["task"], "-", "-", "(not available)", "")
            continue
        table.add_row(r["task"], r["paper"], str(r["variations"]), "\n".join(r["examples"]),
                      ", ".join(r["unsupported_factors"]) or "-")
    Console().print(table)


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
):
    """Record expert demonstrations (atomic per-episode files + index; reruns skip valid episodes)."""
    from tgm.config import ConfigError, load_config
    from tgm.data.demos import DemoWorkerError, demo_options, generate_demos

    given = {"sim.image_size": image_size, "demos.episodes_per_task": episodes, "demos.workers": workers,
             "demos.seed": seed}   # validated with the config's ranges, before any worker starts
    try:
        cfg = load_config(preset or "smoke", overrides=[f"{k}={v}" for k, v in given.items() if v is not None])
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
    from tgm.config import ConfigError, load_config
    from tgm.data.episodes import CorruptEpisodeError
    from tgm.data.replay.build import ReplayBuildError, build_replay, replay_summary

    extra = [f"replay.checkers={checkers}"] if checkers else []
    extra += [f"replay.observation_layout={layout}"] if layout else []
    try:
        full = load_config(preset, "full", [f"replay.strategy={strategy}", *extra, *(overrides or [])])
        cfg = _apply_clean(full.replay, _split(clean), strategy)
    except ConfigError as e:
        _fail(str(e))
    from tgm.sim.env import env_options

    try:
        manifest = build_replay(demos, cfg, out, sim_options=env_options(full.sim))
    except (ReplayBuildError, CorruptEpisodeError) as e:
        _fail(str(e))
    _print_json(replay_summary(manifest))


def _apply_clean(cfg, names: list[str], strategy: str):
    from tgm.config import ConfigError
    from tgm.data.cleaning import REMEDIES

    if not names:
        names = ["all"] if strategy == "optimized" else ["none"]
    if names == ["none"]:
        return cfg.model_copy(update={"clean": False})
    chosen = set(REMEDIES) if names == ["all"] else set(names)
    unknown = chosen - set(REMEDIES)
    if unknown:
        raise ConfigError(f"unknown remedy {sorted(unknown)}; valid: all, none, {', '.join(REMEDIES)}")
    cleaning = cfg.cleaning.model_copy(update={
        r: getattr(cfg.cleaning, r).model_copy(update={"enabled": r in chosen}) for r in REMEDIES})
    return cfg.model_copy(update={"clean": True, "cleaning": cleaning})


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


@app.command()
def train(
    variant: Variant = typer.Option("full", "--variant", help="a variant file of ablations/variants: the "
                                    "model ablations of Tables I-III or wo_<remedy> (one cleaning remedy off)"),
    preset: Preset = typer.Option("quick", "--preset", help="size of the study: smoke (minutes), quick, standard, "
                                  "paper (the paper's schedule)"),
    replay: Path = typer.Option(..., "--replay", help="replay folder (tgm replay build)"),
    out: Optional[Path] = typer.Option(None, "--out", help="run folder: checkpoints, policy/, manifest.json "
                                       "(default: the content-keyed folder `tgm ablate` uses, so each reuses the other's)"),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="config override, e.g. train.steps=500"),
):
    """Train one variant (progress bar with ETA; resumes from the last checkpoint in OUT)."""
    from tgm.config import ConfigError, load_config, policy_config
    from tgm.core.io import state_dir
    from tgm_flows.common import stage_dir, text_cache_path
    from tgm.train.loop import TrainingDiverged
    from tgm.train.stage import TRAIN

    try:
        cfg = policy_config(load_config(preset, variant, overrides or []))
    except ConfigError as e:
        _fail(str(e))
    if not (replay / "manifest.json").exists():
        _fail(f"{replay} is not a replay folder (no manifest.json); build one with `tgm replay build`")
    work = state_dir() / "work"
    key = TRAIN.key(cfg.model_dump(mode="json"), {"replay": replay})
    out = out or stage_dir(work, "train", variant, key)
    from tgm.core.lock import LockBusy
    from tgm.core.stage import owned
    from tgm.data.replay.reader import CorruptReplayError
    from tgm.train.checkpoint import CheckpointError

    try:
        with owned(out):   # one writer per training folder: a second `tgm train` on it is refused
            manifest = TRAIN.finished(out, key)
            if manifest is None:
                manifest = TRAIN.run(cfg, {"replay": replay}, out, key, text_cache=str(text_cache_path(work)))
    except TrainingDiverged as e:
        _fail(str(e), 1)
    except (LockBusy, CorruptReplayError, CheckpointError) as e:
        _fail(str(e))
    _print_json({"out": str(out), **{k: v for k, v in manifest.items() if k not in ("history",)}})


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option(..., "--policy", help="CHECKPOINT folder | oracle | random"),
    suite: Suite = typer.Option("rlbench", "--suite", help="rlbench (Table I/III tasks) or colosseum (Table II "
                                "perturbations)"),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks", help="default: the suite's tasks",
                                              autocompletion=_names(_task_names)),
    perturbations: Optional[List[str]] = typer.Option(None, "--perturbations", help="colosseum settings"),
    episodes: int = typer.Option(25, "--episodes", min=1, help="episodes per task and setting in each repeat"),
    repeats: int = typer.Option(4, "--repeats", min=1, help="evaluation repeats (the tables' mean and std are "
                                "over them)"),
    workers: int = typer.Option(2, "--workers", min=1, help="simulator worker processes"),
    max_actions: int = typer.Option(25, "--max-actions", help="keyframe actions per episode (RLBench: 25)"),
    out: Path = typer.Option(..., "--out", help="evaluation folder (episodes.jsonl, summary.json)"),
    strips: Optional[List[str]] = typer.Option(None, "--strip", help="episodes to save as PNG strips, e.g. failures"),
    split: Split = typer.Option("test", "--split", help="seed range: test (held-out seeds, the reported tables), val "
                              "(validation seeds, for recipe choices) or train (the demos' own seeds)"),
    seed: int = typer.Option(0, "--seed", min=0, help="--split train: the demos' first training seed"),
):
    """Closed-loop evaluation: per-episode records (JSON lines) + summary JSON; resumable."""
    from tgm.evaluate.plan import EvaluationError, check_split
    from tgm.evaluate.policies import PolicyLoadError
    from tgm.evaluate.suites import evaluate
    from tgm.sim.perturb import UnknownPerturbationError
    from tgm.sim.tasks import UnknownTaskError

    if max_actions < 1:
        _fail(f"--max-actions must be at least 1 (got {max_actions})")
    try:
        check_split(split)
    except EvaluationError as e:
        _fail(f"--split: {e}")
    from tgm.core.lock import LockBusy
    from tgm.core.stage import owned

    try:
        with owned(out):   # one writer per evaluation folder: two would append to one episodes.jsonl
            summary = evaluate(policy, suite, _split(tasks) or None, _split(perturbations) or None,
                               episodes=episodes, repeats=repeats, workers=workers, out_dir=out,
                               strip_episodes=_split(strips), max_actions=max_actions, split=split,
                               train_first_seed=seed)
    except (EvaluationError, PolicyLoadError, UnknownTaskError, UnknownPerturbationError, ValueError,
            LockBusy) as e:
        _fail(str(e))
    _print_json(summary)


@app.command()
def ablate(
    preset: Preset = typer.Option("quick", "--preset", help="size of the study: smoke (minutes), quick, standard, "
                                  "paper (the paper's schedule)"),
    variants: Optional[List[str]] = typer.Option(None, "--variants", help="default: the six of Tables I-III (full, wo_ctm, wo_itm, "
                                                  "wo_cib, depth_branch, baseline); wo_<remedy> variants when named",
                                                  autocompletion=_names(_variant_names)),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks", help="default: the preset's tasks",
                                              autocompletion=_names(_task_names)),
    seed: Optional[int] = typer.Option(None, "--seed", help="first training seed of the demos"),
    runner: str = typer.Option("local", "--runner", parser=_runner, metavar="<local|dask-local|dask://HOST:PORT>",
                               help="Prefect task runner: local (a thread pool), dask-local (a local Dask "
                                    "cluster) or dask://HOST:PORT (an existing Dask scheduler)"),
    refresh: Optional[List[str]] = typer.Option(None, "--refresh", help="stages to recompute"),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri", envvar="MLFLOW_TRACKING_URI", help=TRACKING_HELP),
    experiment: Optional[str] = typer.Option(None, "--experiment", help="default: tgm-<preset>"),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="config override for every variant"),
    variant_set: Optional[List[str]] = typer.Option(None, "--set-variant",
                                                    help="override for one variant: VARIANT:key=value"),
    work_dir: Optional[Path] = typer.Option(None, "--work-dir", help="stage outputs (default: .tgm/work)"),
    train_seeds: Optional[List[str]] = typer.Option(None, "--train-seeds",
                                                    help="train every variant on each seed, e.g. 0,1,2 "
                                                         "(tables pool the seeds; CIs cover seed variance)"),
):
    """Run the whole study as a Prefect flow: demos, replays, training of every variant, both evaluation
    suites, and the paper's tables compiled from MLflow. Reruns reuse every finished stage."""
    from tgm_flows.common import use_embedded_prefect

    use_embedded_prefect()
    from tgm.core.lock import LockBusy
    from tgm_flows.ablation import (
        AblationParameterError,
        check_experiment,
        check_refresh,
        check_train_seeds,
        plan,
        run_ablation,
    )
    from tgm.track.mlflow_store import TrackingError

    _stop_promptly()

    vo: dict[str, list[str]] = {}
    for item in variant_set or []:
        v, sep, kv = item.partition(":")
        if not sep or "=" not in kv:
            _fail(f"--set-variant {item!r} must look like VARIANT:section.key=value")
        vo.setdefault(v, []).append(kv)
    try:
        seeds = [int(x) for x in _split(train_seeds)] or None
    except ValueError:
        _fail(f"--train-seeds takes integers, e.g. 0,1,2; got {train_seeds}")
    try:
        cfgs = plan(preset, _split(variants) or None, _split(tasks) or None, seed, overrides, vo)
        check_train_seeds(seeds, next(iter(cfgs.values())))
        check_refresh(_split(refresh))
        check_experiment(experiment, preset)
    except AblationParameterError as e:
        _fail(str(e))
    try:
        res = run_ablation(preset, _split(variants) or None, _split(tasks) or None, seed, tracking_uri, experiment,
                           runner, _split(refresh) or None, overrides, vo, str(work_dir) if work_dir else None,
                           train_seeds=seeds)
    except (AblationParameterError, ValueError, LockBusy, TrackingError) as e:
        _fail(str(e))
    _print_json(res)
    if res["failures"]:
        raise typer.Exit(1)


@app.command()
def report(
    experiment: str = typer.Option("tgm-quick", "--experiment", help="the study's MLflow experiment"),
    out: Path = typer.Option(..., "--out", help="folder for the tables and plots"),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri", envvar="MLFLOW_TRACKING_URI", help=TRACKING_HELP),
    parent_run: Optional[str] = typer.Option(None, "--parent-run", help="default: the latest ablation run"),
    work_dir: Optional[Path] = typer.Option(None, "--work-dir", help="the studies' stage outputs, whose failed "
                                            "tracking calls are logged first (default: .tgm/work)"),
    markdown: str = typer.Option("report.md", "--markdown",
                                 help="name of the Markdown file with every table (docs/: RESULTS.md)"),
    remedies_experiment: Optional[str] = typer.Option(
        None, "--remedies-experiment", help="a study of full against wo_<remedy> variants in the same store "
        "(e.g. tgm-remedies): its remedy pairs get their own section"),
):
    """Regenerate every table and plot from the tracking store (deterministic: same runs, same files), after
    logging what a study could not log (``tracking_error.json`` in its stage folders) onto its study run."""
    from tgm.config import ConfigError, check_name
    from tgm_reports.compile import compile_report
    from tgm.core.io import state_dir
    from tgm.track import sync
    from tgm.track.mlflow_store import Tracker, TrackingError

    try:
        check_name(experiment, "experiment")
        tracker = Tracker(tracking_uri, experiment, create=False)
        sync.sync(work_dir or state_dir() / "work", tracker, log=lambda m: typer.echo(m, err=True))
        if parent_run is None:   # the newest study that finished, not a crashed or still running one
            latest = tracker.latest_parent()
            if latest is None:
                raise LookupError(f"experiment {experiment!r} has no finished study run")
            parent_run = latest.info.run_id
            typer.echo(f"study: {latest.info.run_name} ({parent_run}), the newest finished study of "
                       f"{experiment}", err=True)
        check_name(markdown, "--markdown")
        if remedies_experiment is not None:
            check_name(remedies_experiment, "--remedies-experiment")
        written = compile_report(experiment, out, tracking_uri=tracking_uri, parent_run_id=parent_run,
                                 markdown=markdown, remedies_experiment=remedies_experiment)
    except (LookupError, ConfigError, TrackingError) as e:
        _fail(str(e))
    _print_json({k: str(v) for k, v in written.items()})


@app.command()
def ui(experiment: str = typer.Option("tgm-quick", "--experiment", help="the study's MLflow experiment"),
       tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri", envvar="MLFLOW_TRACKING_URI",
                                                  help="MLflow store or server (http(s)://: its UI is used)"),
       port: int = typer.Option(5000, "--port", help="port of the local UI"),
       host: str = typer.Option("127.0.0.1", "--host", help="address the local UI listens on")):
    """Start the MLflow UI on the project's store and print the URL of the study's runs (Ctrl-C stops it); on
    an http(s) tracking server, print the study's URL there."""
    import signal

    from tgm.config import ConfigError, check_name
    from tgm.track.mlflow_store import TrackingError
    from tgm.track.ui import start_ui, stop_ui

    try:
        check_name(experiment, "experiment")
    except ConfigError as e:
        _fail(str(e))

    def stop(signum, frame):   # SIGTERM stops the server as Ctrl-C does
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    proc = None
    try:   # from here on a signal, wherever it lands, stops the server (started in its own session)
        try:
            proc, url = start_ui(tracking_uri, host=host, port=port, experiment=experiment, parent_run_id="latest")
        except (TrackingError, LookupError) as e:
            _fail(str(e))
        typer.echo(url)
        if proc is not None:      # None: a tracking server serves its own UI
            proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        stop_ui(proc, timeout_s=2)   # then SIGKILL (the UI holds no unsaved state): ends within seconds


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
