"""MLflow tracking for tgm: the one place that talks to MLflow (see ``mlflow_store``)."""

from tgm.track.mlflow_store import (
    DEFAULT_EXPERIMENT,
    PARENT_STAGE,
    PARENT_TAG,
    STAGES,
    Tracker,
    clean_params,
    default_tracking_uri,
    flatten,
    get_tracker,
    git_commit,
    is_secret_key,
    project_home,
    resolve_tracking_uri,
)
from tgm.track.ui import start_ui, stop_ui

__all__ = [
    "DEFAULT_EXPERIMENT", "PARENT_STAGE", "PARENT_TAG", "STAGES", "Tracker", "clean_params",
    "default_tracking_uri", "flatten", "get_tracker", "git_commit", "is_secret_key", "project_home",
    "resolve_tracking_uri", "start_ui", "stop_ui",
]
