"""Running the tgm CLI from tests: an environment without the user's Prefect and MLflow settings, and a run in its
own process group that is killed whole on timeout, so its Prefect server and workers cannot outlive it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def tgm_env(home: Path, **extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PREFECT_", "MLFLOW_"))}
    env.update(TGM_HOME=str(home), TGM_CACHE=str(home / "cache"), PYTHONUNBUFFERED="1", **extra)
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
