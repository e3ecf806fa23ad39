"""Where a run comes from: the git commit (MLflow's own tag), the Python/platform facts and run-relevant
environment variables (secrets redacted), the hardware."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from tgm.core.io import source_checkout
from tgm.track.secrets import REDACTED, is_secret_key, redact_value

GIT_COMMIT_TAG = "mlflow.source.git.commit"
GIT_DIRTY_TAG = "git_dirty"

ENV_PREFIXES = ("TGM_", "MLFLOW_", "PREFECT_", "OMP_", "MKL_", "CUDA_VISIBLE_DEVICES", "TORCH_")


def environment_params() -> dict[str, str]:
    """Python/platform facts and the run-relevant environment variables, secrets redacted."""
    import platform

    out = {"env.python": platform.python_version(), "env.platform": platform.platform(),
           "env.cpu_count": str(os.cpu_count())}
    for k in sorted(os.environ):
        if k.startswith(ENV_PREFIXES):
            out[f"env.{k}"] = REDACTED if is_secret_key(k) else redact_value(os.environ[k])
    return out


def _gpus() -> str | None:
    """E.g. ``1xNVIDIA H100 80GB HBM3``; torch is consulted only if the process already imported it."""
    import sys

    torch = sys.modules.get("torch")
    try:
        if torch is not None and torch.cuda.is_available():
            return f"{torch.cuda.device_count()}x{torch.cuda.get_device_name(0)}"
    except Exception:  # noqa: BLE001
        pass
    return None


def hardware_description() -> str:
    """E.g. ``1xNVIDIA H100 80GB HBM3 + 16 CPU cores`` or ``CPU (2 cores)``."""
    cores, gpus = os.cpu_count() or 1, _gpus()
    return f"{gpus} + {cores} CPU cores" if gpus else f"CPU ({cores} cores)"


def machine_description() -> str:
    """The machine a study ran on, for its report: CPU model, cores, memory and GPUs, e.g.
    ``AMD EPYC, 2 cores, 23.4 GiB`` or ``..., 16 cores, 128.0 GiB; GPUs: 1xNVIDIA H100`` (torch is consulted only
    if the process already imported it)."""
    import platform

    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), model)
    except OSError:
        pass
    parts = [model, f"{os.cpu_count() or 1} cores"]
    try:
        import psutil

        parts.append(f"{psutil.virtual_memory().total / 2**30:.1f} GiB")
    except Exception:  # noqa: BLE001
        pass
    gpus = _gpus()
    return ", ".join(parts) + (f"; GPUs: {gpus}" if gpus else "")


def _prefect_flow_run_id() -> str | None:
    import sys

    if "prefect" not in sys.modules:
        return None
    try:
        from prefect.runtime import flow_run

        return str(flow_run.id) if flow_run.id else None
    except Exception:  # noqa: BLE001
        return None


def git_state(cwd: Path | None = None) -> tuple[str | None, bool]:
    """(HEAD commit of the project, whether tracked files have uncommitted changes); (None, False) outside git."""
    try:
        cwd = cwd or source_checkout() or Path.cwd()
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return sha, bool(dirty)
    except Exception:
        return None, False


def git_commit(cwd: Path | None = None) -> str | None:
    """HEAD commit of the project (``+dirty`` suffix with uncommitted changes); None outside git."""
    sha, dirty = git_state(cwd)
    return None if sha is None else sha + ("+dirty" if dirty else "")


def git_tags() -> dict[str, str]:
    """``mlflow.source.git.commit`` (MLflow's own tag: the UI shows and links it) and ``git_dirty``."""
    sha, dirty = git_state()
    return {GIT_COMMIT_TAG: sha, GIT_DIRTY_TAG: str(dirty).lower()} if sha else {}
