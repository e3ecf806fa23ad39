"""The `tgm` command: tasks, demos, replay, train, eval, report, ablate, ui."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from tgm.cli.common import (  # noqa: F401 - the choices and helpers of every command
    TRACKING_HELP,
    Preset,
    Split,
    Suite,
    Variant,
    _fail,
    _names,
    _print_json,
    _runner,
    _split,
    _task_names,
    _variant_names,
)
from tgm.cli.data import demos_app, replay_app

# rich_markup_mode=None: click's plain one-line errors (a bad choice names every valid value on one line that a
# script or grep can read; rich's error box wraps it at the terminal width)
app = typer.Typer(add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False, rich_markup_mode=None,
                  help="TGM-VLA: simulated benchmark, policy, ablations and paper tables.")
app.add_typer(demos_app, name="demos")
app.add_typer(replay_app, name="replay")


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
    from tgm.track.store import use_http_defaults

    use_http_defaults()   # a tracking server that does not answer fails in seconds; URIs never printed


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


@app.command()
def tasks(as_json: bool = typer.Option(False, "--json", help="machine-readable output")):
    """List the tasks with their variations and example instructions."""
    from tgm.sim.tasks import TASK_NAMES, get_task, paper_source

    rows = []
    for name in TASK_NAMES:
        t = get_task(name)
        rows.append({"task": name, "paper": paper_source(name), "variations": t.n_variations,
                     "examples": t.instructions(0)[:3], "unsupported_factors": dict(t.unsupported_factors)})
    if as_json:
        _print_json(rows)
        return
    from rich.console import Console
    from rich.table import Table

    if not sys.stdout.isatty():   # a pipe: one tab-separated line per task, nothing cut (--json for all of it)
        for r in rows:
            typer.echo("\t".join([r["task"], r["paper"], str(r["variations"]), r["examples"][0],
                                  ",".join(r["unsupported_factors"]) or "-"]))
        return
    table = Table(title="tgm tasks")
    width = max(len(r["task"]) for r in rows)
    table.add_column("task", no_wrap=True, min_width=width)   # names are copied and grepped: never cut
    for col in ("paper", "variations", "example instructions (variation 0)", "factors not applicable"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["task"], r["paper"], str(r["variations"]), "\n".join(r["examples"]),
                      ", ".join(r["unsupported_factors"]) or "-")
    Console().print(table)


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
    from tgm.config import ConfigError, load_config
    from tgm.core.io import state_dir
    from tgm.core.lock import LockBusy
    from tgm.data.replay.reader import CorruptReplayError
    from tgm.train.checkpoint import CheckpointError
    from tgm.train.loop import TrainingDiverged
    from tgm_flows.plan import train_call

    try:
        cfg = load_config(preset, variant, overrides or [])
    except ConfigError as e:
        _fail(str(e))
    if not (replay / "manifest.json").exists():
        _fail(f"{replay} is not a replay folder (no manifest.json); build one with `tgm replay build`")
    call = train_call(cfg, replay, state_dir() / "work", out)
    try:   # one writer per training folder: a second `tgm train` on it is refused
        manifest, _ = call.run_here()
    except TrainingDiverged as e:
        _fail(str(e), 1)
    except (LockBusy, CorruptReplayError, CheckpointError) as e:
        _fail(str(e))
    _print_json({"out": str(call.out), **{k: v for k, v in manifest.items() if k not in ("history",)}})


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option(..., "--policy", help="CHECKPOINT folder | oracle | random"),
    suite: Suite = typer.Option("rlbench", "--suite", help="rlbench (Table I/III tasks) or colosseum (Table II "
                                "perturbations)"),
    tasks: Optional[List[str]] = typer.Option(None, "--tasks", help="default: the suite's tasks",
                                              autocompletion=_names(_task_names)),
    perturbations: Optional[List[str]] = typer.Option(None, "--perturbations", help="colosseum settings"),
    episodes: Optional[int] = typer.Option(None, "--episodes", min=1, help="episodes per task and setting in each "
                                           "repeat (default: the eval section's, 25)"),
    repeats: Optional[int] = typer.Option(None, "--repeats", min=1, help="evaluation repeats (the tables' mean and "
                                          "std are over them; default: the eval section's, 4)"),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="simulator worker processes (default: the "
                                          "eval section's, 2)"),
    max_actions: Optional[int] = typer.Option(None, "--max-actions", help="keyframe actions per episode (default: "
                                              "the eval section's, RLBench's 25)"),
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

    from tgm.config import ConfigError, validate_config

    if max_actions is not None and max_actions < 1:
        _fail(f"--max-actions must be at least 1 (got {max_actions})")
    try:
        check_split(split)
    except EvaluationError as e:
        _fail(f"--split: {e}")
    given = {"episodes": episodes, "repeats": repeats, "workers": workers, "max_actions": max_actions}
    try:   # the flags override the eval section's defaults (tgm.config.EvalConfig)
        ev = validate_config({"eval": {k: v for k, v in given.items() if v is not None}}).eval
    except ConfigError as e:
        _fail(str(e))
    from tgm.core.lock import LockBusy
    from tgm.core.stage import owned

    try:
        with owned(out):   # one writer per evaluation folder: two would append to one episodes.jsonl
            summary = evaluate(policy, suite, _split(tasks) or None, _split(perturbations) or None,
                               episodes=ev.episodes, repeats=ev.repeats, workers=ev.workers, out_dir=out,
                               strip_episodes=_split(strips), max_actions=ev.max_actions, split=split,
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
    sweep: Optional[str] = typer.Option(None, "--sweep", metavar="KEY=V1,V2,..",
                                        help="the study once per value of a numeric config key (e.g. "
                                             "train.steps=2400,9600,19200 or demos.episodes_per_task=10,20,40), "
                                             "then the scaling report; default experiment tgm-<preset>-sweep"),
):
    """Run the whole study as a Prefect flow: demos, replays, training of every variant, both evaluation
    suites, and the paper's tables compiled from MLflow. Reruns reuse every finished stage."""
    from tgm_flows.common import use_embedded_prefect

    use_embedded_prefect()
    from tgm.core.lock import LockBusy
    from tgm_flows.ablation import AblationParameterError, StudySpec, run_ablation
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
    try:   # the study's one specification, validated (every variant's config built) before any work
        spec = StudySpec.of(preset=preset, variants=_split(variants) or None, tasks=_split(tasks) or None, seed=seed,
                            train_seeds=seeds, tracking_uri=tracking_uri, experiment=experiment, runner=runner,
                            refresh=_split(refresh), overrides=list(overrides or []), variant_overrides=vo,
                            work_dir=str(work_dir) if work_dir else None, sweep=sweep)
        res = run_ablation(spec)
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
    sweep: Optional[str] = typer.Option(None, "--sweep", metavar="KEY", help="the scaling report of the "
                                        "experiment's sweep over KEY (tgm ablate --sweep) instead of one study's"),
):
    """Regenerate every table and plot from the tracking store (deterministic: same runs, same files), after
    logging what a study could not log (``tracking_error.json`` in its stage folders) onto its study run."""
    from tgm.config import ConfigError, check_name
    from tgm_reports.compile import compile_report
    from tgm.core.io import state_dir
    from tgm.track import sync
    from tgm.track.mlflow_store import Tracker, TrackingError

    from tgm.track.store import use_http_defaults

    use_http_defaults(tracking_uri)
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
        if sweep is not None:
            from tgm_reports.scaling import compile_scaling

            written = compile_scaling(experiment, sweep, out, tracking_uri,
                                      markdown if markdown != "report.md" else "scaling.md")
            _print_json({k: str(v) for k, v in written.items()})
            return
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

    from tgm.track.store import use_http_defaults

    use_http_defaults(tracking_uri)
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
