"""Running the tgm CLI from tests: an environment without the user's Prefect and MLflow settings, and a run in its
own process group that is killed whole on timeout, so its Prefect server and workers cannot outlive it.

The CLI's flows talk to one Prefect server per pytest worker (``shared_prefect_api``), started on first use, instead
of each command starting Prefect's temporary server on a fresh database (~15 s a study); ``tgm_env(home,
ephemeral=True)`` keeps the embedded defaults for the tests that check that path."""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# the periodic services Prefect's temporary server does not run either (deployments, schedules, work pools,
# cancellation, pauses, concurrency leases): flows run from the CLI need none of them
_OFF_SERVICES = ("SCHEDULER", "LATE_RUNS", "FOREMAN", "CANCELLATION_CLEANUP", "PAUSE_EXPIRATIONS", "REPOSSESSOR",
                 "CLEANUP_RECONCILER")
_server: dict = {}


def _without_settings(*prefixes: str) -> dict:
    return {k: v for k, v in os.environ.items() if not k.startswith(prefixes)}


def _death_signal():
    """A function for ``preexec_fn`` that has the child sent SIGTERM when the pytest worker dies, even by SIGKILL
    (Linux's PR_SET_PDEATHSIG; libc is loaded here, before the fork, so the child imports nothing); None elsewhere."""
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return None
    return lambda: prctl(1, signal.SIGTERM)


def _start_server(home: Path) -> tuple[subprocess.Popen, str]:
    from tgm.track.ui import free_port

    port = free_port()
    env = _without_settings("PREFECT_", "MLFLOW_")
    env.update(PREFECT_HOME=str(home), PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1",
               PREFECT_SERVER_UI_ENABLED="false", PREFECT_SERVER_LOGGING_LEVEL="WARNING",
               **{f"PREFECT_SERVER_SERVICES_{s}_ENABLED": "false" for s in _OFF_SERVICES})
    log = open(home / "server.log", "a")
    proc = subprocess.Popen([str(Path(sys.executable).with_name("prefect")), "server", "start", "--host",
                             "127.0.0.1", "--port", str(port)], env=env, stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=_death_signal())
    log.close()
    url = f"http://127.0.0.1:{port}/api"
    deadline = time.monotonic() + 300
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    return proc, url
        except OSError:
            pass
        time.sleep(0.25)
    _kill_server(proc)
    raise RuntimeError(f"the tests' Prefect server did not start:\n{(home / 'server.log').read_text()[-3000:]}")


def shared_prefect_api() -> str:
    """This process's Prefect server (``prefect server start`` on 127.0.0.1, its own PREFECT_HOME in a temporary
    folder), started on first use and again if it died (a port taken between choosing and binding it); it is
    killed at exit, its process group whole (and by the session fixture of conftest.py)."""
    proc = _server.get("proc")
    if proc is not None and proc.poll() is None:
        return _server["url"]
    if "home" not in _server:
        _server["home"] = Path(tempfile.mkdtemp(prefix="tgm-tests-prefect-"))
        atexit.register(stop_shared_prefect)
    for attempt in range(3):
        try:
            _server["proc"], _server["url"] = _start_server(_server["home"])
            return _server["url"]
        except RuntimeError:
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def _kill_server(proc: subprocess.Popen) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
            proc.wait(10)
            return
        except subprocess.TimeoutExpired:
            continue
        except ProcessLookupError:
            proc.wait()
            return


def stop_shared_prefect() -> None:
    proc = _server.pop("proc", None)
    if proc is not None:
        _kill_server(proc)
    home = _server.pop("home", None)
    if home is not None:
        shutil.rmtree(home, ignore_errors=True)


def tgm_env(home: Path, ephemeral: bool = False, **extra: str) -> dict:
    """The CLI's environment for a test home: its flows on this worker's shared Prefect server, with Prefect's home
    (and so its result storage, ``$PREFECT_HOME/storage``) where the embedded defaults would put it, under the test
    home; or, ``ephemeral``, no Prefect settings at all (the embedded defaults: a temporary server per command)."""
    env = _without_settings("PREFECT_", "MLFLOW_")
    env.update(TGM_HOME=str(home), TGM_CACHE=str(home / "cache"), PYTHONUNBUFFERED="1")
    if not ephemeral:
        env.update(PREFECT_API_URL=shared_prefect_api(),
                   PREFECT_HOME=str(Path(home).expanduser().resolve() / ".tgm" / "prefect"))
    env.update(extra)
    return env


def kill_group(proc: subprocess.Popen, grace_s: float = 30.0) -> None:
    """SIGTERM the process group (tgm cleans up after it), then SIGKILL whatever is left of it."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        pass
    except ProcessLookupError:
        return
    try:
        os.killpg(proc.pid, signal.SIGKILL)   # a leader that hung, or children that outlived it
    except ProcessLookupError:
        pass


def run_group(cmd, env: dict | None, timeout: float) -> subprocess.CompletedProcess:
    """``cmd`` with captured text output in its own process group; on timeout the whole group is killed first."""
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(proc)
        out, err = proc.communicate()
        raise subprocess.TimeoutExpired(proc.args, timeout, output=out, stderr=err) from None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_tgm(args, env: dict, timeout: float) -> subprocess.CompletedProcess:
    return run_group([sys.executable, "-m", "tgm.cli", *args], env, timeout)
