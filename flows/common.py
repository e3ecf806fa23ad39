"""What every flow shares: the project's embedded defaults, content keys, stage folders, task runners, and
running a stage in its own process.

Flows only orchestrate: the stages are plain functions in ``tgm/`` (``generate_demos``, ``build_replay``,
``train_policy``, ``evaluate``, ``compile_report``). A stage's output folder is named by its *content key*
(``tgm.core.stage``: its config sections, its inputs' identities and its import closure's source), so a rerun with
the same inputs and code finds the finished folder (its manifest) and a changed variant gets a new folder.
"""

from __future__ import annotations

import os
from pathlib import Path

from tgm.core.io import state_dir


_USER_PREFECT_VARIABLES = ("PREFECT_API_URL", "PREFECT_HOME", "PREFECT_PROFILE", "PREFECT_PROFILES_PATH",
                           "PREFECT_API_KEY")


def user_prefect_configuration() -> str | None:
    """What Prefect configuration the user has, if any: a ``PREFECT_*`` variable that chooses the server or
    profile, or a profiles file (``~/.prefect/profiles.toml``, written by ``prefect config set`` and
    ``prefect cloud login``) whose active profile sets anything. None: nothing is configured."""
    for name in _USER_PREFECT_VARIABLES:
        if os.environ.get(name):
            return f"${name}"
    path = Path("~/.prefect/profiles.toml").expanduser()
    if not path.is_file():
        return None
    try:
        import tomllib

        data = tomllib.loads(path.read_text())
    except Exception:  # noqa: BLE001 - Python 3.10 has no tomllib; an unreadable file is still the user's
        return str(path)
    active = data.get("active") or "ephemeral"
    settings = dict((data.get("profiles") or {}).get(active) or {})
    settings.pop("PREFECT_SERVER_ALLOW_EPHEMERAL_MODE", None)    # Prefect's own default profile says only this
    return f"{path} (profile {active!r})" if settings or active not in ("ephemeral", "default") else None


def use_embedded_prefect() -> None:
    """Prefect's ephemeral server and result storage under the project's folder, but only when the user has no
    Prefect configuration of their own (``user_prefect_configuration``): a configured API URL, profile or
    Prefect Cloud login is used as it is, with none of these defaults. Call before importing prefect."""
    if user_prefect_configuration() is not None:
        return
    home = state_dir()
    (home / "prefect" / "storage").mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("PREFECT_HOME", str(home / "prefect"))
    os.environ.setdefault("PREFECT_LOCAL_STORAGE_PATH", str(home / "prefect" / "storage"))
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "300")
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "INFO")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")


_interrupt_hooks: list = []


def on_interrupt(fn) -> None:
    """Call ``fn()`` when a flow of this process is stopped by Ctrl-C or SIGTERM (the CLI arms its watchdog)."""
    _interrupt_hooks.append(fn)


def interrupted() -> None:
    for fn in list(_interrupt_hooks):
        fn()


def stage_dir(work: Path, stage: str, name: str, key: str) -> Path:
    return Path(work) / stage / f"{name}-{key}"


def text_cache_path(work: Path) -> Path:
    """The instruction-feature cache a study's training runs share (the text encoder is frozen)."""
    return Path(work) / "cache" / "text_features.safetensors"


def cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one, e.g. a container's share)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:          # macOS, Windows
        return max(1, os.cpu_count() or 1)


def local_work_dir(work_dir) -> Path:
    """``work_dir`` as a local folder; an object-store or other URL (``s3://bucket/w``, ``gs://``, ``file://``)
    is refused, since the stages read and write their folders with local file operations."""
    import re

    text = str(work_dir)
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]+:/", text):
        raise ValueError(f"work_dir {text!r} is a URL; the work folder must be a local (or mounted) path: object "
                         "stores are not supported yet (mount the bucket, e.g. with s3fs, and pass the mount point)")
    return Path(text)


# ------------------------------------------------------------------------------------------------------ GPUs
def visible_gpus() -> list[str]:
    """The GPUs this machine lends to stages: the ids in ``CUDA_VISIBLE_DEVICES`` when it is set, else CUDA's
    device count (none on a CPU build)."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is not None:
        return [g.strip() for g in env.split(",") if g.strip() and g.strip() != "-1"]
    try:
        import torch

        return [str(i) for i in range(torch.cuda.device_count())]
    except ImportError:  # pragma: no cover
        return []


def stage_gpus(stage_name: str, cfg_json: dict) -> int:
    """The GPUs a stage declares: a training stage ``train.devices`` of them when it trains on CUDA (``train.device``
    "cuda..." or "auto" on a machine that shows GPUs); every other stage none (simulation runs on the CPU)."""
    if stage_name != "train":
        return 0
    train = (cfg_json or {}).get("train", {})
    device = str(train.get("device", "auto"))
    if device.startswith("cuda") or (device == "auto" and visible_gpus()):
        return int(train.get("devices", 1))
    return 0


class GpuLeases:
    """The local runner's GPU allocator: a stage that declares n GPUs waits for n free ones of ``visible_gpus``
    and runs with ``CUDA_VISIBLE_DEVICES`` set to them, so concurrent trainings never share a GPU."""

    def __init__(self, gpus: list[str] | None = None):
        import threading

        self._gpus = gpus
        self._busy: set[str] = set()
        self._cond = threading.Condition()

    @property
    def gpus(self) -> list[str]:
        return visible_gpus() if self._gpus is None else self._gpus

    def acquire(self, n: int) -> list[str]:
        if n <= 0:
            return []
        gpus = self.gpus
        if n > len(gpus):
            raise RuntimeError(f"a stage needs {n} GPUs but this machine shows {len(gpus)} "
                               f"(CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES')!r}); set "
                               "train.devices or train.device=cpu")
        with self._cond:
            while len([g for g in gpus if g not in self._busy]) < n:
                self._cond.wait()
            ids = [g for g in gpus if g not in self._busy][:n]
            self._busy.update(ids)
            return ids

    def release(self, ids: list[str]) -> None:
        with self._cond:
            self._busy.difference_update(ids)
            self._cond.notify_all()


GPU_LEASES = GpuLeases()


def dask_resources(gpus: int):
    """The Dask worker resources a stage needs (``GPU=n``), as an annotation around its submission: the scheduler
    runs it only on a worker started with ``--resources GPU=...``. Outside Dask the annotation does nothing."""
    from contextlib import nullcontext

    if gpus <= 0:
        return nullcontext()
    try:
        import dask
    except ImportError:  # pragma: no cover - the dask extra
        return nullcontext()
    return dask.annotate(resources={"GPU": gpus})


def check_dask_workers(address: str) -> None:
    """Every worker of the Dask cluster at ``address`` must reach the flow's Prefect server: a worker on another
    host without ``PREFECT_API_URL`` is given the flow's one, and without one on the flow either the run is
    refused (the worker would start a server of its own, whose task runs the flow never sees). Workers on this
    host (127.0.0.1) share its Prefect home and need none."""
    from urllib.parse import urlparse

    from distributed import Client

    def remote(worker: str) -> bool:
        return (urlparse(worker).hostname or "") not in ("127.0.0.1", "localhost", "::1")

    url = os.environ.get("PREFECT_API_URL")
    with Client(address, timeout=30) as client:
        missing = [w for w, v in client.run(lambda: os.environ.get("PREFECT_API_URL")).items()
                   if not v and remote(w)]
        if not missing:
            return
        if not url:
            raise ValueError(f"the Dask workers {missing} have no PREFECT_API_URL and neither has this flow: start a "
                             "Prefect server the workers can reach (prefect server start --host 0.0.0.0) and set "
                             "PREFECT_API_URL for the flow and the workers")
        client.run(os.environ.__setitem__, "PREFECT_API_URL", url, workers=missing)


def make_task_runner(spec: str | None, max_workers: int):
    """``local`` (default): a bounded thread pool, never more workers than cores (each heavy stage runs in
    its own process); ``dask-local``: a local Dask cluster; ``dask://HOST:PORT``: an existing Dask scheduler."""
    spec = spec or "local"
    if spec == "local":
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=max(1, min(max_workers, cores())))
    if spec == "dask-local" or spec.startswith("dask://") or spec.startswith("tcp://"):
        try:
            from prefect_dask import DaskTaskRunner
        except ImportError as e:  # pragma: no cover - the dask extra is installed by install.sh
            raise ValueError("the Dask runners need the 'dask' extra: pip install -e '.[dask]'") from e
        if spec == "dask-local":
            return DaskTaskRunner(cluster_kwargs={"n_workers": max(1, min(max_workers, cores())),
                                                  "threads_per_worker": 1, "processes": False,
                                                  "dashboard_address": None})
        address = "tcp://" + spec.split("://", 1)[1]
        check_dask_workers(address)
        return DaskTaskRunner(address=address)
    raise ValueError(f"unknown runner {spec!r}; valid: local, dask-local, dask://HOST:PORT")


class StageTimeout(TimeoutError):
    """A stage ran past its wall-clock limit and was killed with its processes."""


def stage_timeout_s() -> float:
    """The wall-clock limit of one stage: ``$TGM_STAGE_TIMEOUT_S``, default three days (a paper-scale training run
    takes about one on a GPU); a hung stage is killed then, never waited on forever."""
    return float(os.environ.get("TGM_STAGE_TIMEOUT_S") or 3 * 24 * 3600)


def kill_process_tree(pid: int, include_self: bool = True) -> None:
    """SIGKILL ``pid``'s descendants (evaluation workers under a stage process, a temporary server) and ``pid``."""
    import psutil

    try:
        root = psutil.Process(pid)
        procs = root.children(recursive=True) + ([root] if include_self else [])
    except psutil.NoSuchProcess:
        return
    for p in procs:
        try:
            p.kill()
        except psutil.Error:
            pass


def run_isolated(fn, *args, isolate: bool = True, timeout_s: float | None = None, gpus: int = 0, **kwargs):
    """Call ``fn`` in a fresh process (torch at one thread, a simulator crash cannot take the flow down, and
    stages really run in parallel on separate cores); ``isolate=False`` calls it here. ``timeout_s``: past it
    the process (and its children) is killed and ``StageTimeout`` raised; so is it when this call is interrupted.
    ``gpus``: the process gets that many GPUs of its own (``GPU_LEASES``, ``CUDA_VISIBLE_DEVICES``)."""
    if not isolate:
        return fn(*args, **kwargs)
    ids = GPU_LEASES.acquire(gpus)
    try:
        return _run_process(fn, args, kwargs, timeout_s, {"CUDA_VISIBLE_DEVICES": ",".join(ids)} if gpus else {})
    finally:
        GPU_LEASES.release(ids)


def _run_process(fn, args, kwargs, timeout_s, env: dict):
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures import TimeoutError as FuturesTimeout

    ex = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"))
    try:
        fut = ex.submit(_call, fn, args, kwargs, env)
        try:
            return fut.result(timeout=timeout_s)
        except FuturesTimeout:
            _kill_pool(ex)
            raise StageTimeout(f"{getattr(fn, '__qualname__', fn)} ran past its limit of {timeout_s:.0f} s and was "
                               f"killed (TGM_STAGE_TIMEOUT_S sets the limit)") from None
        except BaseException:   # Ctrl-C, SIGTERM, a Prefect cancellation: the stage process goes too
            _kill_pool(ex)
            raise
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _kill_pool(ex) -> None:
    for proc in list((getattr(ex, "_processes", None) or {}).values()):
        if proc.pid:
            kill_process_tree(proc.pid)


def _call(fn, args, kwargs, env=None):
    os.environ.update(env or {})
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    return fn(*args, **kwargs)
