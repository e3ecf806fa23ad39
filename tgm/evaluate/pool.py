"""Running planned episodes: the episode worker (a policy and its envs) and the crash-recovering process pool.

Workers are processes ('forkserver' by default: forked from a server that imported torch and the simulator once;
or 'spawn'); each builds its ``EpisodeWorker`` once (the policy, and one env per (task, setting)). An exception in
an episode (simulator or policy) is retried once in a fresh env; a second failure is recorded as ``sim_crash`` with
the error. A worker process that dies (a segfault in the simulator) breaks the pool: ``CrashRecoveringPool``
restarts it and retries the episodes that were in flight, recording ``sim_crash`` after the second loss. An
episode still running after ``episode_timeout_s`` (a hung simulator) is killed with its worker process and recorded
as ``sim_hang``; the episodes in flight beside it are re-run. ``run_in_process`` runs the episodes in this process
on one ``EpisodeWorker`` (no isolation; used by tests and for debugging).
"""

from __future__ import annotations

import os
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from tgm.evaluate.plan import NONE, record_key
from tgm.evaluate.rollout import crash_record, run_episode


class EpisodeWorker:
    """A policy and one env per (task, setting), built once; ``run`` plays one planned episode.

    ``worker_args`` of the runners below are this constructor's arguments: (policy spec, policy kwargs, env kwargs
    {image_size, cameras, max_actions}, render 'auto' | 'always' | 'never', retries)."""

    def __init__(self, policy_spec, policy_kwargs: dict, env_kwargs: dict, render: str, retries: int,
                 threads: int = 1):
        os.environ.setdefault("OMP_NUM_THREADS", str(threads))
        os.environ.setdefault("MKL_NUM_THREADS", str(threads))
        from tgm.evaluate.policies import load_policy, policy_needs_observation

        self.policy = load_policy(policy_spec, **(policy_kwargs or {}))
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(threads)
        if render == "auto":
            self.render = policy_needs_observation(self.policy)
        else:
            self.render = render == "always"
        self.envs: dict = {}
        self.env_kwargs = dict(env_kwargs)
        self.retries = int(retries)

    def close(self) -> None:
        for env in self.envs.values():
            try:
                env.close()
            except Exception:  # noqa: BLE001
                pass
        self.envs = {}

    def env(self, task: str, setting: str):
        from tgm.sim.env import TgmEnv

        key = (task, setting)
        env = self.envs.get(key)
        if env is None:
            kw = self.env_kwargs
            env = TgmEnv(task, image_size=kw.get("image_size", 128), cameras=kw.get("cameras"),
                         control_hz=kw.get("control_hz", 5.0), physics_hz=kw.get("physics_hz", 240.0),
                         ik_iterations=kw.get("ik_iterations", 100),
                         perturbation=None if setting == NONE else setting, max_actions=kw.get("max_actions", 25))
            self.envs[key] = env
        return env

    def drop_env(self, task: str, setting: str) -> None:
        env = self.envs.pop((task, setting), None)
        if env is not None:
            try:
                env.close()
            except Exception:  # noqa: BLE001
                pass

    def run(self, spec: dict, strip_path: str | None = None) -> dict:
        """Run one planned episode; never raises for an episode's own failure."""
        meta = {k: spec[k] for k in ("suite", "task", "setting", "repeat", "episode", "seed", "split") if k in spec}
        meta["worker_pid"] = os.getpid()
        errors = []
        t0 = time.perf_counter()
        for attempt in range(1, self.retries + 2):
            try:
                env = self.env(spec["task"], spec["setting"])
                rec = run_episode(env, self.policy, spec["seed"], max_actions=self.env_kwargs["max_actions"],
                                  render=self.render, strip_path=strip_path, meta=meta)
                rec["attempts"] = attempt
                if errors:
                    rec["retried_errors"] = errors
                return rec
            except Exception as e:  # noqa: BLE001
                errors.append(f"{type(e).__name__}: {e}")
                tb = traceback.format_exc()
                self.drop_env(spec["task"], spec["setting"])   # the simulator may be in a bad state: rebuild it
        rec = crash_record(spec["task"], spec["seed"], None if spec["setting"] == NONE else spec["setting"],
                           tb, meta, time.perf_counter() - t0)
        rec["attempts"] = self.retries + 1
        rec["retried_errors"] = errors
        return rec


def run_in_process(todo, strip_for, emit, worker_args: tuple) -> None:
    """Episodes one after another on one ``EpisodeWorker`` in this process; ``emit(record)`` after each."""
    worker = EpisodeWorker(*worker_args)
    try:
        for spec in todo:
            emit(worker.run(spec, strip_for(spec)))
    finally:
        worker.close()


# A pool worker process's own EpisodeWorker: the pool's initializer builds it in that process and the episodes
# submitted there run on it (a ProcessPoolExecutor gives its submitted functions no other per-process state).
_process_worker: EpisodeWorker | None = None


# what a forkserver imports once, so that its workers start without importing torch and the simulator
_PRELOAD = ["torch", "pybullet", "tgm.evaluate.pool", "tgm.evaluate.policies", "tgm.model.policy", "tgm.sim.env"]


def _start_process_worker(environ: dict, *worker_args) -> None:
    global _process_worker
    # a forkserver's child has the server's environment, not the pool owner's: take the owner's
    os.environ.clear()
    os.environ.update(environ)
    _process_worker = EpisodeWorker(*worker_args)


def _run_on_process_worker(spec: dict, strip_path: str | None) -> dict:
    return _process_worker.run(spec, strip_path)


def hang_record(spec: dict, seconds: float, limit: float) -> dict:
    """The record of an episode killed after its wall-clock limit (a hung simulator or policy): never dropped."""
    rec = crash_record(spec["task"], spec["seed"], None if spec["setting"] == NONE else spec["setting"],
                       f"the episode ran past its wall-clock limit of {limit:.0f} s and was killed with its worker",
                       {k: spec[k] for k in ("suite", "task", "setting", "repeat", "episode", "seed", "split")
                        if k in spec}, seconds)
    rec["failure_cause"] = "sim_hang"
    return rec


def _kill_workers(pool) -> None:
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            proc.kill()
        except Exception:  # noqa: BLE001 - already gone
            pass


def _clean_spec(spec: dict) -> dict:
    return {k: v for k, v in spec.items() if not k.startswith("_")}


def machine_cores() -> int:
    """The cores this process may run on (its affinity mask where the OS has one)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:          # macOS, Windows
        return max(1, os.cpu_count() or 1)


class CrashRecoveringPool:
    """Episodes on a process pool, at most ``workers`` in flight. When a worker process dies the pool is rebuilt;
    the episodes that were in flight are re-run one at a time (so the culprit is known), and an episode whose
    process dies ``retries + 1`` times when run alone is recorded as ``sim_crash``."""

    def __init__(self, worker_args: tuple, workers: int, start_method: str, retries: int,
                 episode_timeout_s: float | None = None):
        # sized on the machine the pool runs on (a Dask worker's, not the flow's): never more processes than cores
        self.worker_args, self.workers = tuple(worker_args), max(1, min(int(workers), machine_cores()))
        self.start_method, self.retries = start_method, retries
        self.episode_timeout_s = episode_timeout_s

    def run(self, todo, strip_for, emit) -> None:
        """Run every spec of ``todo`` (in plan order as far as ``workers`` allows); ``emit(record)`` as each ends."""
        import multiprocessing as mp

        workers, retries = self.workers, self.retries
        # forkserver where the platform has it (not Windows): workers fork with the heavy imports done
        method = self.start_method if self.start_method in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(method)
        if method == "forkserver":
            ctx.set_forkserver_preload(_PRELOAD)
        queue = list(todo)[::-1]       # pop() from the end keeps plan order
        suspects: list[dict] = []      # in flight when a worker died: re-run alone
        deaths: dict[tuple, int] = {}  # worker deaths of an episode run alone
        while queue or suspects:
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_start_process_worker,
                                       initargs=(dict(os.environ), *self.worker_args))
            inflight: dict = {}        # future -> (spec, ran alone, submitted at)
            broken = False
            try:
                while True:
                    while not broken and not any(sp.get("_suspect") for sp, _, _ in inflight.values()):
                        if suspects and not inflight:
                            spec = suspects.pop()
                        elif not suspects and queue and len(inflight) < workers:
                            spec = queue.pop()
                        else:
                            break
                        alone = not inflight and (spec.get("_suspect", False) or workers == 1)
                        try:
                            fut = pool.submit(_run_on_process_worker, _clean_spec(spec), strip_for(spec))
                        except BrokenProcessPool:   # a worker died since the last wait: the in-flight futures say who
                            (suspects if spec.get("_suspect") else queue).append(spec)
                            broken = True
                            break
                        inflight[fut] = (spec, alone, time.monotonic())
                    if not inflight:
                        break
                    limit = self.episode_timeout_s
                    left = None if limit is None else max(0.0, min(t for _, _, t in inflight.values()) + limit
                                                          - time.monotonic())
                    done, _ = wait(list(inflight), timeout=left, return_when=FIRST_COMPLETED)
                    if not done:   # an episode ran past its wall-clock limit: kill the workers, re-run the others
                        now = time.monotonic()
                        for fut, (spec, _, started) in list(inflight.items()):
                            if now - started >= limit:
                                emit(hang_record(spec, now - started, limit))
                            else:
                                queue.append(spec)
                        inflight.clear()
                        _kill_workers(pool)
                        break
                    for fut in done:
                        spec, alone, _ = inflight.pop(fut)
                        try:
                            rec = fut.result()
                        except BrokenProcessPool:
                            broken = True
                            key = record_key(spec)
                            if alone:
                                deaths[key] = deaths.get(key, 0) + 1
                            if deaths.get(key, 0) > retries:
                                rec = crash_record(spec["task"], spec["seed"],
                                                   None if spec["setting"] == NONE else spec["setting"],
                                                   "the worker process died (simulator crash) on every attempt",
                                                   {k: spec[k] for k in ("suite", "task", "setting", "repeat",
                                                                         "episode", "seed")})
                                rec["attempts"] = deaths[key]
                            else:
                                suspects.append({**spec, "_suspect": True})
                                continue
                        emit(rec)
                    if broken and not inflight:
                        break
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
