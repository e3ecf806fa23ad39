"""What the `tgm` commands share: the choices (checked by typer before any work), errors and JSON output."""

from __future__ import annotations

import json
from typing import List, Literal, Optional

import typer

# the choices: Literal types, so typer checks them before any work, lists them in --help and completes them
from tgm.config import PRESETS, VARIANTS  # constants; tgm.config loads no preset at import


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


Preset = Literal[PRESETS]
Variant = Literal[VARIANTS]
Suite = Literal["rlbench", "colosseum"]
Split = Literal["train", "val", "test"]
Strategy = Literal["conventional", "optimized"]
Checkers = Literal["sim", "none"]
Layout = Literal["auto", "per_camera_images", "compact"]
ExportFormat = Literal["lerobot", "robomimic"]


def _runner(value: str) -> str:
    """--runner: local, dask-local or dask://HOST:PORT (a free-form address, so a checked string, not a Literal)."""
    from tgm_flows.spec import AblationParameterError, check_runner

    try:
        return check_runner(value)
    except AblationParameterError as e:
        raise typer.BadParameter(str(e)) from None


TRACKING_HELP = "MLflow tracking URI: a store or an http(s) server (default: the project's SQLite store)"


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


