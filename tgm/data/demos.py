"""The demos stage: run scripted experts in parallel worker processes and fill an EpisodeStore.

Per task, the first N seeds (in seed order) on which the expert succeeds are kept; failed demos are discarded
and counted. With ``balance_variations`` a seed is taken only while its variation (drawn from the seed, as the env
does) has fewer than ceil(N / variations) demos, so every variation gets its share, as RLBench collects demos per
variation (the first 40 seeds split open_drawer's three drawers 10 / 11 / 19). Results are deterministic whatever
the number of workers. Each finished episode is written
atomically by its worker and entered into the index at once, so an interrupted run loses at most the
episodes in flight, and a rerun skips every valid episode (and every seed already known to fail).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

from tgm.config import DemoConfig, SimConfig
from tgm.core.io import hash_obj, write_manifest
from tgm.data.episodes import EpisodeStore, episode_filename, verify_episode
from tgm.sim.seeds import train_seeds
from tgm.sim.tasks import check_tasks

_WORKER_ENVS: dict = {}


class DemoWorkerError(RuntimeError):
    """A demo worker process died (the simulator crashed it); the episodes recorded so far are kept."""


def _worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")


NO_NAMING = "no_such_naming"   # a (seed, candidate) that cannot be named: skipped, not a failed demo


def _failed_key(task, perturbation, seed, named=0) -> str:
    return f"{task}/{perturbation}/{seed}" + (f"/named{named}" if named else "")


def _record(job: tuple) -> dict:
    """Worker: record one demo (task, seed, naming, perturbation) and save it when successful."""
    from tgm.sim.env import NoSuchNaming, TgmEnv
    from tgm.sim.expert import record_demo

    task, seed, named, perturbation, env_kw, max_keyframes, out_dir = job
    key = (task, perturbation, env_kw)
    env = _WORKER_ENVS.get(key)
    if env is None:
        env = _WORKER_ENVS[key] = TgmEnv(task, perturbation=perturbation, **dict(env_kw))
    head = {"task": task, "seed": seed, "named": named, "perturbation": perturbation}
    try:
        ep, stats = record_demo(env, seed, max_keyframes=max_keyframes, named=named)
    except NoSuchNaming:
        return {**head, "success": False, "failure": NO_NAMING}
    except Exception as e:  # noqa: BLE001 - a simulator crash is a failed demo, never a lost run
        _WORKER_ENVS.pop(key, None)
        return {**head, "success": False, "failure": f"sim_crash: {type(e).__name__}: {e}"}
    entry = {**head, "success": ep.success,
             "failure": stats["failure"], "seconds": stats["seconds"], "frames": stats["frames"],
             "keyframes": stats["keyframes"]}
    if ep.success:
        entry.update(EpisodeStore(out_dir).add(ep))
        entry.update(_keyframe_agreement(ep))
    return entry


def _pool_results(pool, jobs, root):
    futures = [pool.submit(_record, j) for j in jobs]
    try:
        for fut in as_completed(futures):
            yield fut.result()
    except BrokenProcessPool:
        raise DemoWorkerError(f"a demo worker process died (the simulator aborted: out of memory or a crash); "
                              f"the episodes recorded so far are kept in {root}, rerun to continue") from None


def _keyframe_agreement(ep) -> dict:
    try:
        from tgm.data.keyframes import discover_episode_keyframes, keyframe_agreement
    except ImportError:
        return {}
    found = discover_episode_keyframes(ep)
    return {"heuristic_agreement": keyframe_agreement(ep.keyframes, found)}


def _variation_counts(entries, task, perturbation) -> Counter:
    """Recorded scenes of ``task`` (under ``perturbation``) per variation (a scene's other namings not counted)."""
    return Counter(e.get("variation") for e in entries if e["task"] == task and e.get("perturbation") == perturbation
                   and not e.get("named"))


def demo_options(demos, sim) -> dict:
    """``generate_demos`` keyword arguments configured by the ``demos`` and ``sim`` sections of an
    ``ExperimentConfig`` (``tgm.config.DemoConfig`` and ``SimConfig``, or their JSON dicts)."""
    from tgm.config import DemoConfig, SimConfig
    from tgm.sim.env import env_options

    d = DemoConfig.model_validate(demos) if isinstance(demos, dict) else demos
    s = SimConfig.model_validate(sim) if isinstance(sim, dict) else sim
    return {"seed": d.seed, "workers": d.workers, "max_attempts_factor": d.max_attempts_factor,
            "balance_variations": d.balance_variations, "name_each": d.name_each,
            "max_keyframes": s.max_episode_keyframes, **env_options(s)}


_DEMOS, _SIM = DemoConfig(), SimConfig()   # the defaults' one home: tgm.config


def generate_demos(tasks, episodes: int, out_dir, seed: int = _DEMOS.seed, workers: int = _DEMOS.workers,
                   perturbation: str | None = None, image_size: int = _SIM.image_size,
                   max_attempts_factor: float = _DEMOS.max_attempts_factor, progress: bool = True,
                   balance_variations: bool = _DEMOS.balance_variations, name_each: bool = _DEMOS.name_each,
                   cameras=None,
                   control_hz: float = _SIM.control_hz, physics_hz: float = _SIM.physics_hz,
                   ik_iterations: int = _SIM.ik_iterations, max_keyframes: int = _SIM.max_episode_keyframes) -> dict:
    """Generate ``episodes`` successful demos per task into ``out_dir``; returns the manifest.

    The environment options (``image_size`` ... ``ik_iterations``) are ``TgmEnv``'s; ``max_keyframes``: a demo
    whose expert needs more keyframe actions is discarded. ``demo_options(cfg.demos, cfg.sim)`` gives all of them
    (and seed, workers, max_attempts_factor, balance_variations, name_each) from a config. ``name_each``: each
    scene of a task whose instruction names one of look-alikes (``Task.namings``) is recorded once per candidate
    that can be named, the expert replanned onto it; every naming counts as a demo."""
    from tgm.sim.cameras import CAMERA_NAMES
    from tgm.sim.perturb import check_factor

    tasks = check_tasks(tasks)
    if perturbation:
        perturbation = check_factor(perturbation)
    if episodes < 1:
        raise ValueError("episodes must be at least 1")
    workers = max(1, min(int(workers), os.cpu_count() or 1))
    store = EpisodeStore(out_dir)
    store.root.mkdir(parents=True, exist_ok=True)
    index = store.read_index()
    eps = index.setdefault("episodes", {})
    failed = index.setdefault("failed", {})
    # forget entries whose file is gone or corrupt: they will be regenerated
    for name in list(eps):
        if verify_episode(store.root / name) is not None:
            del eps[name]
    env_kw = (("image_size", int(image_size)), ("cameras", tuple(cameras or CAMERA_NAMES)),
              ("control_hz", float(control_hz)), ("physics_hz", float(physics_hz)),
              ("ik_iterations", int(ik_iterations)))
    t0 = time.perf_counter()
    planner = _SeedPlanner(tasks, episodes, seed, perturbation, eps, failed, max_attempts_factor,
                           balance_variations, name_each, (env_kw, int(max_keyframes), str(store.root)))
    bar = _progress(episodes * len(tasks), initial=sum(min(episodes, planner.have(t)) for t in tasks),
                    enabled=progress)
    n_new, n_failed = _record_demos(planner, workers, store, index, bar)
    per_task = {t: planner.have(t) for t in tasks}
    manifest = {
        "stage": "demos", "tasks": tasks, "episodes_per_task": episodes, "seed": seed,
        "perturbation": perturbation, "image_size": image_size, "episodes": per_task,
        "failed_discarded": {t: sum(1 for k, v in failed.items() if k.startswith(f"{t}/{perturbation}/")
                                    and v != NO_NAMING) for t in tasks},
        "new_episodes": n_new, "new_failures": n_failed,
        "bytes": sum(e.get("bytes", 0) for e in eps.values()), "wall_time_s": round(time.perf_counter() - t0, 2),
        "content_hash": store.content_hash(),
        "config_hash": hash_obj([tasks, episodes, seed, perturbation, image_size, balance_variations,
                                 *([name_each] if name_each else []),
                                 {k: list(v) if isinstance(v, tuple) else v for k, v in env_kw},
                                 max_keyframes, max_attempts_factor]),
        "balance_variations": balance_variations, "name_each": name_each,
        "variations": {t: {str(v): n for v, n in sorted(_variation_counts(eps.values(), t, perturbation).items())}
                       for t in tasks},
        "heuristic_keyframe_agreement": _mean_agreement(eps.values()),
        "incomplete": {t: n for t, n in per_task.items() if n < episodes},
    }
    write_manifest(store.root, manifest)
    return manifest


class _SeedPlanner:
    """Which (seed, naming) jobs to record next, per task: consecutive seeds from ``seed`` (each with its
    ``Task.namings`` candidates under ``name_each``, else the instruction's own), skipping those recorded or
    failed before, at most ``max_attempts`` per task, and (balanced) at most ``quota`` scenes per variation."""

    def __init__(self, tasks, episodes, seed, perturbation, eps, failed, max_attempts_factor, balance_variations,
                 name_each, job_args):
        import math

        from tgm.sim.tasks import get_task

        self.tasks, self.episodes, self.perturbation, self.eps, self.failed = tasks, episodes, perturbation, eps, \
            failed
        self.job_args = job_args   # (env options, max keyframes, the store's root) of every job
        self.max_attempts = int(episodes * max_attempts_factor) + 5
        self.state = {t: {"next": seed, "named": 0, "attempts": 0} for t in tasks}
        self.task_objs = {t: get_task(t) for t in tasks}
        self.namings = {t: self.task_objs[t].namings if name_each and not perturbation else 1 for t in tasks}
        self.quota = {t: math.ceil(episodes / self.task_objs[t].n_variations) if balance_variations else episodes
                      for t in tasks}

    def have(self, task) -> int:
        return sum(1 for e in self.eps.values() if e["task"] == task and e.get("perturbation") == self.perturbation)

    def _known(self, task, s, named) -> bool:
        return (episode_filename(task, s, self.perturbation, named) in self.eps) or \
            (_failed_key(task, self.perturbation, s, named) in self.failed)

    def _advance(self, t) -> tuple[int, int]:
        st = self.state[t]
        s, k = st["next"], st["named"]
        st["named"] = (k + 1) % self.namings[t]
        st["next"] += st["named"] == 0
        return s, k

    def next_jobs(self) -> list:
        """The next batch of jobs (each batch is recorded before the next is planned)."""
        from tgm.sim.env import seed_variation

        jobs = []
        for t in self.tasks:
            need = self.episodes - self.have(t)
            st, obj = self.state[t], self.task_objs[t]
            balanced = self.quota[t] < self.episodes
            if balanced:   # scenes per variation: recorded, then counting this batch's as queued
                counts = _variation_counts(self.eps.values(), t, self.perturbation)
            skipped = 0
            while need > 0 and st["attempts"] < self.max_attempts:
                s, k = self._advance(t)
                if k == 0:
                    train_seeds(s, 1)
                if self._known(t, s, k):
                    st["attempts"] += self.failed.get(_failed_key(t, self.perturbation, s, k)) != NO_NAMING
                    continue
                # a variation at its quota waits (bounded: a variation whose expert keeps failing cannot stall)
                if balanced and k == 0:
                    v = seed_variation(obj, s)
                    if counts[v] >= self.quota[t] and skipped < 100 * obj.n_variations:
                        skipped += 1
                        st["next"], st["named"] = s + 1, 0     # the scene's other namings go with it
                        continue
                    counts[v] += 1
                st["attempts"] += 1
                jobs.append((t, s, k, self.perturbation, *self.job_args))
                need -= 1
        return jobs


def _record_demos(planner: _SeedPlanner, workers: int, store, index: dict, bar) -> tuple[int, int]:
    """Record the planner's batches until it has none (the index written after every result); (new, failed)."""
    eps, failed = index["episodes"], index["failed"]
    ctx = mp.get_context("spawn")
    # a ProcessPoolExecutor, not multiprocessing.Pool: a worker that dies (a simulator abort) breaks the pool and
    # every pending result raises, where Pool would replace the worker and wait forever for its lost job
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init) if workers > 1 else None
    n_new, n_failed = 0, 0
    try:
        while True:
            jobs = planner.next_jobs()
            if not jobs:
                break
            results = _pool_results(pool, jobs, store.root) if pool else map(_record, jobs)
            for r in results:
                if r["success"]:
                    eps[r["file"]] = {k: v for k, v in r.items() if k not in ("seconds",)}
                    n_new += 1
                    bar.update(1)
                else:
                    failed[_failed_key(r["task"], r["perturbation"], r["seed"], r["named"])] = r.get("failure")
                    n_failed += r.get("failure") != NO_NAMING
                store.write_index(index)
    except BaseException:
        if pool:   # in-flight demos are lost anyway (their files are atomic): do not wait for them
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.kill()
        raise
    finally:
        if pool:
            pool.shutdown(wait=True, cancel_futures=True)
        bar.close()
    return n_new, n_failed


def _mean_agreement(entries) -> dict:
    vals = [e["heuristic_agreement"] for e in entries if e.get("heuristic_agreement")]
    if not vals:
        return {}
    keys = [k for k, v in vals[0].items() if isinstance(v, (int, float))]
    return {k: round(sum(v[k] for v in vals) / len(vals), 4) for k in keys}


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="demos", unit="ep", disable=not enabled, dynamic_ncols=True)

