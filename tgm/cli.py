"""The `tgm` command: tasks, demos, replay, train, eval, report, ablate, ui."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import List, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="TGM-VLA: simulated benchmark, policy, ablations and paper tables.")
demos_app = typer.Typer(no_args_is_help=True, help="Generate, verify and look at expert demonstrations.")
app.add_typer(demos_app, name="demos")
replay_app = typer.Typer(no_args_is_help=True, help="Build and compare replay buffers (Sec. III-A).")
app.add_typer(replay_app, name="replay")


def _fail(msg: str, code: int = 2):
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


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

    table = Table(title="tgm tasks")
    for col in ("task", "paper", "variations", "example instructions (variation 0)", "factors not applicable"):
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
    preset: Optional[str] = typer.Option(None, "--preset", help="take tasks/episodes/seed/workers from a preset"),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks", help="task names (repeat or comma-separate)"),
    episodes: Optional[int] = typer.Option(None, "--episodes", help="successful demos per task"),
    seed: Optional[int] = typer.Option(None, "--seed", help="first training seed"),
    perturbation: Optional[str] = typer.Option(None, "--perturbation", help="COLOSSEUM factor"),
    workers: Optional[int] = typer.Option(None, "--workers", help="worker processes (at most the core count)"),
    image_size: Optional[int] = typer.Option(None, "--image-size"),
):
    """Record expert demonstrations (atomic per-episode files + index; reruns skip valid episodes)."""
    from tgm.config import ConfigError, load_config
    from tgm.data.demos import demo_options, generate_demos

    try:
        cfg = load_config(preset or "smoke")
    except ConfigError as e:
        _fail(str(e))
    d = cfg.demos
    episodes = episodes if episodes is not None else d.episodes_per_task
    opts = {**demo_options(d, cfg.sim), "workers": workers or d.workers, "seed": d.seed if seed is None else seed}
    if image_size:
        opts["image_size"] = image_size
    try:
        manifest = generate_demos(_split(tasks) or d.tasks, episodes, out, perturbation=perturbation, **opts)
    except ValueError as e:
        _fail(str(e))
    _print_json(manifest)
    if manifest["incomplete"]:
        _fail(f"some tasks have fewer than {episodes} successful demos: {manifest['incomplete']}", 1)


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
def demos_show(store: Path = typer.Argument(...), episode: int = typer.Option(0, "--episode", "-e"),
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


@replay_app.command("build")
def replay_build(
    demos: Path = typer.Option(..., "--demos", help="demo store folder"),
    out: Path = typer.Option(..., "--out", help="replay folder to write"),
    strategy: str = typer.Option("optimized", "--strategy", help="conventional | optimized"),
    clean: Optional[List[str]] = typer.Option(
        None, "--clean", help="cleaning remedies to apply: all, none, or names (motion_saliency, ik_retreat, "
        "via_points, curvature_peaks, clearance_offset); default: all for optimized, none for conventional"),
    preset: str = typer.Option("quick", "--preset"),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="config override, e.g. replay.demo_aug_every=5"),
    checkers: Optional[str] = typer.Option(None, "--checkers", help="physics checkers for the IK-retreat and "
                                           "via-point remedies: sim (rebuild each episode's PyBullet scene) or "
                                           "none; default: the config's replay.checkers"),
    layout: Optional[str] = typer.Option(None, "--layout", help="observation layout: auto, per_camera_images, "
                                         "compact (default: the config's, auto)"),
):
    """Build a replay from demos and print its JSON summary (bytes, counts per kind/task, temporal histogram)."""
    from tgm.config import ConfigError, load_config
    from tgm.data.episodes import CorruptEpisodeError
    from tgm.data.replay.build import ReplayBuildError, build_replay, replay_summary

    if strategy not in ("conventional", "optimized"):
        _fail(f"unknown strategy {strategy!r}; valid: conventional, optimized")
    if checkers is not None and checkers not in ("sim", "none"):
        _fail(f"unknown checkers {checkers!r}; valid: sim, none")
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
def replay_compare(a: Path = typer.Argument(...), b: Path = typer.Argument(...),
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
    variant: str = typer.Option("full", "--variant", help="a variant file of ablations/variants: full, wo_ctm, wo_itm, wo_cib, "
                                 "depth_branch, baseline, wo_<remedy>"),
    preset: str = typer.Option("quick", "--preset"),
    replay: Path = typer.Option(..., "--replay", help="replay folder (tgm replay build)"),
    out: Optional[Path] = typer.Option(None, "--out", help="run folder: checkpoints, policy/, manifest.json "
                                       "(default: the content-keyed folder `tgm ablate` uses, so each reuses the other's)"),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="config override, e.g. train.steps=500"),
):
    """Train one variant (progress bar with ETA; resumes from the last checkpoint in OUT)."""
    from tgm.config import ConfigError, load_config
    from tgm.flows.common import project_home, stage_dir, text_cache_path
    from tgm.train.loop import TrainingDiverged
    from tgm.train.stage import TRAIN

    try:
        cfg = load_config(preset, variant, overrides or [])
    except ConfigError as e:
        _fail(str(e))
    if not (replay / "manifest.json").exists():
        _fail(f"{replay} is not a replay folder (no manifest.json); build one with `tgm replay build`")
    work = project_home() / "work"
    key = TRAIN.key(cfg.model_dump(mode="json"), {"replay": replay})
    out = out or stage_dir(work, "train", variant, key)
    manifest = TRAIN.finished(out, key)
    if manifest is None:
        try:
            manifest = TRAIN.run(cfg, {"replay": replay}, out, key, text_cache=str(text_cache_path(work)))
        except TrainingDiverged as e:
            _fail(str(e), 1)
    _print_json({"out": str(out), **{k: v for k, v in manifest.items() if k not in ("history",)}})


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option(..., "--policy", help="CHECKPOINT folder | oracle | random"),
    suite: str = typer.Option("rlbench", "--suite", help="rlbench | colosseum"),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks"),
    perturbations: Optional[List[str]] = typer.Option(None, "--perturbations", help="colosseum settings"),
    episodes: int = typer.Option(25, "--episodes"),
    repeats: int = typer.Option(4, "--repeats"),
    workers: int = typer.Option(2, "--workers"),
    max_actions: int = typer.Option(25, "--max-actions", help="keyframe actions per episode (RLBench: 25)"),
    out: Path = typer.Option(..., "--out"),
    strips: Optional[List[str]] = typer.Option(None, "--strip", help="episodes to save as PNG strips, e.g. failures"),
    split: str = typer.Option("test", "--split", help="seed range: test (held-out seeds, the reported tables), val "
                              "(validation seeds, for recipe choices) or train (the demos' own seeds)"),
    seed: int = typer.Option(0, "--seed", help="--split train: the demos' first training seed"),
):
    """Closed-loop evaluation: per-episode records (JSON lines) + summary JSON; resumable."""
    from tgm.evaluate.plan import EvaluationError, check_split
    from tgm.evaluate.policies import PolicyLoadError
    from tgm.evaluate.suites import evaluate
    from tgm.sim.perturb import UnknownPerturbationError
    from tgm.sim.tasks import UnknownTaskError

    if suite not in ("rlbench", "colosseum"):
        _fail(f"unknown suite {suite!r}; valid: rlbench, colosseum")
    if max_actions < 1:
        _fail(f"--max-actions must be at least 1 (got {max_actions})")
    try:
        check_split(split)
    except EvaluationError as e:
        _fail(f"--split: {e}")
    try:
        summary = evaluate(policy, suite, _split(tasks) or None, _split(perturbations) or None, episodes=episodes,
                           repeats=repeats, workers=workers, out_dir=out, strip_episodes=_split(strips),
                           max_actions=max_actions, split=split, train_first_seed=seed)
    except (EvaluationError, PolicyLoadError, UnknownTaskError, UnknownPerturbationError, ValueError) as e:
        _fail(str(e))
    _print_json(summary)


@app.command()
def ablate(
    preset: str = typer.Option("quick", "--preset", help="smoke | quick | standard | paper"),
    variants: Optional[List[str]] = typer.Option(None, "--variants", help="default: the six of Tables I-III (full, wo_ctm, wo_itm, "
                                                  "wo_cib, depth_branch, baseline); wo_<remedy> variants when named"),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks", help="default: the preset's tasks"),
    seed: Optional[int] = typer.Option(None, "--seed", help="first training seed of the demos"),
    runner: str = typer.Option("local", "--runner", help="local | dask-local | dask://HOST:PORT"),
    refresh: Optional[List[str]] = typer.Option(None, "--refresh", help="stages to recompute"),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri", help="MLflow store (default: project SQLite)"),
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
    from tgm.flows.common import use_embedded_prefect

    use_embedded_prefect()
    from tgm.flows.ablation import (
        AblationParameterError,
        check_train_seeds,
        plan,
        run_ablation,
    )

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
        check_train_seeds(seeds, next(iter(cfgs.values())).train.seed)
    except AblationParameterError as e:
        _fail(str(e))
    try:
        res = run_ablation(preset, _split(variants) or None, _split(tasks) or None, seed, tracking_uri, experiment,
                           runner, _split(refresh) or None, overrides, vo, str(work_dir) if work_dir else None,
                           train_seeds=seeds)
    except (AblationParameterError, ValueError) as e:
        _fail(str(e))
    _print_json(res)
    if res["failures"]:
        raise typer.Exit(1)


@app.command()
def report(
    experiment: str = typer.Option("tgm-quick", "--experiment"),
    out: Path = typer.Option(..., "--out"),
    tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri"),
    parent_run: Optional[str] = typer.Option(None, "--parent-run", help="default: the latest ablation run"),
):
    """Regenerate every table and plot from the tracking store (deterministic: same runs, same files)."""
    from tgm.reports.compile import compile_report

    try:
        written = compile_report(experiment, out, tracking_uri=tracking_uri, parent_run_id=parent_run)
    except LookupError as e:
        _fail(str(e))
    _print_json({k: str(v) for k, v in written.items()})


@app.command()
def ui(experiment: str = typer.Option("tgm-quick", "--experiment"),
       tracking_uri: Optional[str] = typer.Option(None, "--tracking-uri"),
       port: int = typer.Option(5000, "--port"), host: str = typer.Option("127.0.0.1", "--host")):
    """Start the MLflow UI on the project's store and print the URL of the study's runs (Ctrl-C stops it)."""
    from tgm.track.ui import start_ui, stop_ui

    proc, url = start_ui(tracking_uri, host=host, port=port, experiment=experiment, parent_run_id="latest")
    typer.echo(url)
    try:
        proc.wait()
    except KeyboardInterrupt:
        pass
    finally:
        stop_ui(proc)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
