"""Shared helpers for the MLflow tests: creating a SQLite MLflow schema takes ~15 s, so it is made once per
session and copied for each test."""

from __future__ import annotations

import shutil
from pathlib import Path


def make_template(dirpath: Path) -> Path:
    from tgm.track import Tracker

    dirpath.mkdir(parents=True, exist_ok=True)
    Tracker(f"sqlite:///{dirpath / 'mlflow.db'}", "template")
    return dirpath / "mlflow.db"


_TEMPLATE: list[Path] = []


def template_db(tmp_path_factory) -> Path:
    """One schema per test session, shared by every module."""
    if not _TEMPLATE:
        _TEMPLATE.append(make_template(tmp_path_factory.mktemp("mlflow_template")))
    return _TEMPLATE[0]


def fresh_store(template_db: Path, dest: Path) -> str:
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(template_db, dest / "mlflow.db")
    return f"sqlite:///{dest / 'mlflow.db'}"
