"""MLflow tracking for tgm: the one place that talks to MLflow (see ``mlflow_store``); the names it writes and
the reports read are in ``contract``."""

from tgm.track.contract import PARENT_STAGE, PARENT_TAG, STAGES
from tgm.track.mlflow_store import (
    DEFAULT_EXPERIMENT,
    Tracker,
    clean_params,
    default_tracking_uri,
    flatten,
    git_commit,
    is_secret_key,
    resolve_tracking_uri,
)
from tgm.track.ui import start_ui, stop_ui

__all__ = [
    "DEFAULT_EXPERIMENT", "PARENT_STAGE", "PARENT_TAG", "STAGES", "Tracker", "clean_params",
    "default_tracking_uri", "flatten", "git_commit", "is_secret_key",
    "resolve_tracking_uri", "start_ui", "stop_ui",
]
