"""The one place in ``tgm`` that talks to MLflow.

Conventions (the run, tag and metric names the reports read are in ``tgm.track.contract``):

- One experiment per study; one *parent* run per ablation flow run (tag ``stage=study``); one *child* run per
  stage instance (tags ``stage`` in demos|replay|train|evaluate|report, ``variant``, ...), nested through the
  ``mlflow.parentRunId`` tag.
- Everything goes through :class:`mlflow.MlflowClient` with explicit run ids. The fluent API
  (``mlflow.start_run``/``mlflow.log_metric``) keeps a thread-local active-run stack: under a thread pool
  ``nested=True`` silently makes top-level runs and ``log_metric`` without an active run leaks a run that stays
  RUNNING. Nothing here uses it.
- Default store: SQLite at ``<project>/.tgm/mlflow.db`` with artifacts in ``<project>/.tgm/mlartifacts``
  (project = ``$TGM_HOME`` or the repository root). A server is configuration: ``TrackingConfig.uri`` or
  ``MLFLOW_TRACKING_URI``.
- Secrets never reach MLflow: secret-named params and tags and credentials in values are redacted
  (``tgm.track.secrets``).
- Lineage (``tgm.track.lineage``): MLflow's own ``mlflow.source.git.commit`` tag; the demos and replays a run consumed as MLflow datasets
  (``log_inputs``) whose digests are their content hashes.
- A SQLite store is written by one study at a time (``store_lock``: the ablation flow holds it), its schema is
  created under a lock (two fresh processes would race MLflow's migrations), and a server that does not answer
  is reported within seconds (``check_server``), not after MLflow's minutes of retries.

The code: ``store`` (URIs, checks, locks, retries), ``sanitise`` (what MLflow is given), ``tracker`` (runs and
their logging), ``registry`` (models); this module names them all for the importers.
"""

from __future__ import annotations

from tgm.track.lineage import (  # noqa: F401 - re-exported
    GIT_COMMIT_TAG,
    GIT_DIRTY_TAG,
    environment_params,
    git_commit,
    git_state,
    git_tags,
    hardware_description,
)
from tgm.track.registry import POLICY_PACKAGES, Registry, policy_requirements  # noqa: F401
from tgm.track.sanitise import (  # noqa: F401
    BATCH_METRICS,
    BATCH_PARAMS,
    BATCH_TAGS,
    DATASET_DIGEST_MAX,
    MAX_KEY,
    MAX_PARAM_VAL,
    MAX_TAG_VAL,
    _to_str,
    _truncate,
    clean_params,
    clean_tags,
    flatten,
)
from tgm.track.secrets import REDACTED, is_secret_key, looks_secret, redact_tree, redact_value  # noqa: F401
from tgm.track.store import (  # noqa: F401
    HTTP_DEFAULTS,
    TrackingError,
    _is_transient,
    _retry,
    artifact_root_for,
    check_server,
    check_uri,
    default_tracking_uri,
    resolve_tracking_uri,
    sqlite_path,
    store_lock,
    use_http_defaults,
)
from tgm.track.tracker import (  # noqa: F401
    DEFAULT_EXPERIMENT,
    EXPERIMENT_KIND,
    EXPERIMENT_KIND_TAG,
    OWNER_HOST_TAG,
    OWNER_PID_TAG,
    Tracker,
)
