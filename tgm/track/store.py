"""Where the tracking store is and how to reach it: URIs (the project's SQLite store by default), the checks that
refuse a mistyped store or a server that does not answer, the store's write lock, and retries of transient
errors (SQLite's lock errors, a reset connection)."""

from __future__ import annotations

import contextlib
import os
import random
import time
from pathlib import Path

from tgm.track.secrets import redact_value

# ----------------------------------------------------------------------------------------------- locations
def default_tracking_uri(home: Path | None = None) -> str:
    from tgm.core.io import state_dir

    db = (home / ".tgm" if home else state_dir()) / "mlflow.db"
    return f"sqlite:///{db}"


def resolve_tracking_uri(uri: str | None = None) -> str:
    """Explicit ``uri`` (e.g. ``TrackingConfig.uri``) > ``MLFLOW_TRACKING_URI`` > the project's SQLite store."""
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or default_tracking_uri()


def sqlite_path(uri: str) -> Path | None:
    if uri.startswith("sqlite:///"):
        return Path(uri[len("sqlite:///"):])
    return None


class TrackingError(RuntimeError):
    """The tracking store cannot be used (a typo in its URI, a server that does not answer); phrased for the user."""


# a server that does not answer fails in seconds (MLflow's defaults retry for minutes); the user's own values win
HTTP_DEFAULTS = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "3", "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
                 "MLFLOW_HTTP_REQUEST_TIMEOUT": "20",
                 # MLflow prints "View run ... at: <tracking URI>" when a run ends: credentials in the URI and
                 # noise in the CLI's JSON output (tgm ui prints the study's URL)
                 "MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT": "true"}


def check_uri(uri: str, default: bool = False) -> None:
    """Refuse a tracking URI that would silently make a new, empty store: a malformed ``sqlite:`` URI, or a SQLite
    file in a folder that does not exist (a typo). ``default``: the project's own store, whose folder is made."""
    if uri.startswith("sqlite:") and not uri.startswith("sqlite:///"):
        raise TrackingError(f"tracking URI {redact_value(uri)!r}: a SQLite store is sqlite:///ABSOLUTE/PATH.db "
                            f"(three slashes) or sqlite:////abs/path.db")
    db = sqlite_path(uri)
    if db is not None and not default and not db.exists() and not db.parent.is_dir():
        raise TrackingError(f"tracking URI {uri!r}: the folder {db.parent} does not exist (a typo?); create it "
                            f"first to start a new store there")


def check_server(uri: str, timeout_s: float = 10.0) -> None:
    """An http(s) tracking server answers ``/health`` within ``timeout_s``, else ``TrackingError`` (at once, where
    MLflow's own client would retry for minutes)."""
    import urllib.error
    import urllib.request
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(uri)
    if parts.scheme not in ("http", "https"):
        return
    netloc = parts.netloc.rsplit("@", 1)[-1]
    url = urlunsplit((parts.scheme, netloc, parts.path.rstrip("/") + "/health", "", ""))
    try:
        urllib.request.urlopen(url, timeout=timeout_s).close()
    except urllib.error.HTTPError:
        return   # it answered (an auth proxy, an old server without /health): MLflow will say what is wrong
    except OSError as e:
        raise TrackingError(f"the tracking server {redact_value(uri)} does not answer ({e}); start it or pass "
                            f"another --tracking-uri") from None


def store_lock(uri: str, wait_s: float = 0.0):
    """The lock a study holds on a SQLite store (``<db>.lock``) for as long as it writes it; a no-op for servers
    (they serialise their own writes)."""
    from tgm.core.lock import exclusive

    db = sqlite_path(uri)
    if db is None:
        return contextlib.nullcontext()
    return exclusive(db.with_name(db.name + ".lock"), f"the tracking store {db}", wait_s=wait_s)


def artifact_root_for(uri: str) -> str | None:
    """Artifact root beside a SQLite store (``<dir of db>/mlartifacts``); None for servers (they decide)."""
    db = sqlite_path(uri)
    if db is None:
        return None
    return (db.parent / "mlartifacts").resolve().as_uri()


def use_http_defaults(uri: str | None = None) -> None:
    """Put ``HTTP_DEFAULTS`` in this process's environment where the user set none (MLflow's client reads them
    per request), and never print a URI that holds credentials. Called by the entry points (the CLI, the flows),
    never by a constructor."""
    for k, v in HTTP_DEFAULTS.items():
        os.environ.setdefault(k, v)
    if uri and redact_value(uri) != uri:   # credentials in the URI: never printed, whatever the user set
        os.environ["MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT"] = "true"


_LOCKED = ("database is locked", "database table is locked", "busy", "deadlock")
_NETWORK = ("temporarily unavailable", "connection reset", "timed out")


def _is_transient(e: Exception, idempotent: bool = True) -> bool:
    """A lock error means the write did not happen: any call may be retried. A time-out or reset connection may
    come after the server did the work: only idempotent calls are retried on those (MLflow's HTTP client has
    already retried them itself)."""
    msg = str(e).lower()
    return any(s in msg for s in _LOCKED) or (idempotent and any(s in msg for s in _NETWORK))


def _retry(fn, *args, attempts: int = 12, idempotent: bool = True, **kwargs):
    """SQLite under several writer processes answers 'database is locked' now and then: back off and retry.
    ``idempotent=False`` (``create_run``: a second call makes a second run) retries lock errors only."""
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - MLflow wraps sqlalchemy errors in MlflowException
            if i == attempts - 1 or not _is_transient(e, idempotent):
                raise
            time.sleep(min(2.0, 0.05 * 2 ** i) * (0.5 + random.random()))
