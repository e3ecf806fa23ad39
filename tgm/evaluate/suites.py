"""Evaluation suites and the resumable, parallel runner behind ``tgm eval``.

RLBench-style: per task, ``episodes`` episodes on test seeds (``tgm.sim.seeds.test_seed(repeat, episode)``,
disjoint from training seeds), at most ``max_actions`` keyframe actions each, repeated ``repeats`` times with
different seeds. COLOSSEUM-style: the same per perturbation setting ('none', the 12 factors, 'all_factors'); a
perturbed episode keeps the seed, layout, variation and instruction of the unperturbed one. (task, factor) pairs
in a task's ``unsupported_factors`` are skipped and reported.

Output folder: ``episodes.jsonl`` (one record per line, flushed and fsynced per episode), ``summary.json``,
``manifest.json``, ``run.json`` (what the folder is for: the policy and suite, checked on resume) and
``strips/`` (PNG strips of chosen episodes). Rerunning into the same folder skips episodes already recorded,
keyed by (suite, task, setting, repeat, seed); a truncated last line (an interrupted write) is discarded.

Workers are processes ('spawn' by default, or 'forkserver'); each builds the policy once and keeps one env per
(task, setting). An exception in an episode (simulator or policy) is retried once in a fresh env; a second
failure is recorded as ``sim_crash`` with the error. A worker process that dies (a segfault in the simulator)
breaks the pool: the runner restarts it and retries the episodes that were in flight, recording ``sim_crash``
after the second loss. ``workers=0`` runs in this process (no isolation; used by tests and for debugging).
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from tgm.evaluate import stats
from tgm.evaluate.rollout import crash_record, run_episode

SUITES = ("rlbench", "colosseum")
NONE = "none"


class EvaluationError(ValueError):
    """A bad evaluation request (phrased for the person who typed it)."""


# ----------------------------------------------------------------------------------------------- planning


def colosseum_settings() -> list[str]:
    from tgm.sim.perturb import FACTORS

    return [NONE, *FACTORS]      # FACTORS lists the 12 single factors, then all_factors


def resolve_settings(suite: str, perturbations=None) -> list[str]:
    from tgm.sim.perturb import check_factor

    if suite not in SUITES:
        raise EvaluationError(f"unknown suite {suite!r}; valid: {list(SUITES)}")
    if not perturbations:
        return [NONE] if suite == "rlbench" else colosseum_settings()
    out = []
    for p in perturbations:
        key = NONE if str(p).lower() in (NONE, "no_perturbation", "") else check_factor(str(p))
        if key not in out:
            out.append(key)
    return out


def plan_episodes(suite: str, tasks, settings, episodes: int, repeats: int, split: str = "test",
                  train_first_seed: int = 0) -> tuple[list[dict], list[dict]]:
    """(episode specs, skipped (task, setting) pairs with reasons). ``split="test"`` draws held-out seeds;
    ``split="train"`` replays the training seeds (those the demos were generated from, from ``train_first_seed``)."""
    from tgm.sim.seeds import test_seed, train_seeds

    if split not in ("test", "train"):
        raise EvaluationError(f"unknown split {split!r}; valid: test, train")
    from tgm.sim.tasks import get_task

    specs, skipped = [], []
    for task in tasks:
        unsupported = dict(getattr(get_task(task), "unsupported_factors", {}) or {})
        for setting in settings:
            if setting in unsupported:
                skipped.append({"task": task, "setting": setting, "reason": unsupported[setting]})
                continue
            for r in range(repeats):
                for e in range(episodes):
                    seed = (test_seed(r, e) if split == "test"
                            else train_seeds(train_first_seed + r * episodes + e, 1)[0])
                    specs.append({"suite": suite, "task": task, "setting": setting, "repeat": r, "episode": e,
                                  "seed": seed, "split": split})
    return specs, skipped


def record_key(rec: dict) -> tuple:
    return (rec["suite"], rec["task"], rec["setting"], int(rec["repeat"]), int(rec["seed"]))


def wants_strip(spec: dict, selectors) -> bool:
    """Strip selectors: 'E' (episode E of repeat 0, every task and setting), 'TASK:E', 'TASK:SETTING:E',
    'TASK:SETTING:REPEAT:E'; '*' matches anything in a field."""
    for sel in selectors or ():
        parts = str(sel).split(":")
        fields = {1: ("episode",), 2: ("task", "episode"), 3: ("task", "setting", "episode"),
                  4: ("task", "setting", "repeat", "episode")}.get(len(parts))
        if fields is None:
            raise EvaluationError(f"bad strip selector {sel!r}; use E, TASK:E, TASK:SETTING:E or "
                                  "TASK:SETTING:REPEAT:E")
        want = dict(zip(fields, parts))
        want.setdefault("repeat", "0")
        if all(v == "*" or str(spec[k]) == v for k, v in want.items()):
            return True
    return False


# ------------------------------------------------------------------------------------------- record log


class RecordLog:
    """Append-only JSON lines; every line is one complete record (flushed and fsynced per episode)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def load(self, repair: bool = True) -> list[dict]:
        """Complete records in the file. An incomplete last line (an interrupted write) is dropped from the
        file when ``repair`` (so appends start on a fresh line)."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        records, good_end = [], 0
        pos = 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            if nl < 0:
                break          # no newline: an interrupted write
            line = data[pos:nl].strip()
            if line:
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:
                    if data.find(b"\n", nl + 1) >= 0:
                        raise EvaluationError(f"{self.path}: corrupt line at byte {pos} (not the last line)")
                    break
            pos = nl + 1
            good_end = pos
        if repair and good_end < len(data):
            with open(self.path, "r+b") as f:
                f.truncate(good_end)
        return records

    def append(self, record: dict) -> None:
        from tgm.core.io import _json_default

        line = json.dumps(record, sort_keys=True, default=_json_default) + "\n"
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())


# ----------------------------------------------------------------------------------------------- workers

_STATE: dict = {}


def _init_worker(policy_spec, policy_kwargs: dict, env_kwargs: dict, render: str, retries: int,
                 threads: int = 1) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    os.environ.setdefault("MKL_NUM_THREADS", str(threads))
    from tgm.evaluate.policies import load_policy, policy_needs_observation

    policy = load_policy(policy_spec, **(policy_kwargs or {}))
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(threads)
    if render == "auto":
        do_render = policy_needs_observation(policy)
    else:
        do_render = render == "always"
    _close_envs()
    _STATE.update(policy=policy, envs={}, env_kwargs=dict(env_kwargs), render=do_render, retries=int(retries))


def _close_envs() -> None:
    for env in _STATE.get("envs", {}).values():
        try:
            env.close()
        except Exception:  # noqa: BLE001
            pass
    _STATE["envs"] = {}


def _get_env(task: str, setting: str):
    from tgm.sim.env import TgmEnv

    key = (task, setting)
    env = _STATE["envs"].get(key)
    if env is None:
        kw = _STATE["env_kwargs"]
        env = TgmEnv(task, image_size=kw.get("image_size", 128), cameras=kw.get("cameras"),
                     perturbation=None if setting == NONE else setting, max_actions=kw.get("max_actions", 25))
        _STATE["envs"][key] = env
    return env


def _drop_env(task: str, setting: str) -> None:
    env = _STATE["envs"].pop((task, setting), None)
    if env is not None:
        try:
            env.close()
        except Exception:  # noqa: BLE001
            pass


def _run_spec(spec: dict, strip_path: str | None = None) -> dict:
    """Run one planned episode (in a worker); never raises for an episode's own failure."""
    meta = {k: spec[k] for k in ("suite", "task", "setting", "repeat", "episode", "seed", "split") if k in spec}
    meta["worker_pid"] = os.getpid()
    errors = []
    t0 = time.perf_counter()
    for attempt in range(1, _STATE["retries"] + 2):
        try:
            env = _get_env(spec["task"], spec["setting"])
            rec = run_episode(env, _STATE["policy"], spec["seed"], max_actions=_STATE["env_kwargs"]["max_actions"],
                              render=_STATE["render"], strip_path=strip_path, meta=meta)
            rec["attempts"] = attempt
            if errors:
                rec["retried_errors"] = errors
            return rec
        except Exception as e:  # noqa: BLE001
            errors.append(f"{type(e).__name__}: {e}")
            tb = traceback.format_exc()
            _drop_env(spec["task"], spec["setting"])   # the simulator may be in a bad state: rebuild it
    rec = crash_record(spec["task"], spec["seed"], None if spec["setting"] == NONE else spec["setting"],
                       tb, meta, time.perf_counter() - t0)
    rec["attempts"] = _STATE["retries"] + 1
    rec["retried_errors"] = errors
    return rec


# ------------------------------------------------------------------------------------------------ runner


def _progress(total: int, initial: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc=desc, unit="ep", dynamic_ncols=True,
                file=sys.stderr)


def _run_in_process(todo, strip_for, log, bar, init_args, on_record) -> None:
    _init_worker(*init_args)
    try:
        for spec in todo:
            rec = _run_spec(spec, strip_for(spec))
            log.append(rec)
            on_record(rec)
            bar.update(1)
    finally:
        _close_envs()


def _run_pool(todo, strip_for, log, bar, init_args, on_record, workers: int, start_method: str,
              retries: int) -> None:
    """Episodes on a process pool, at most ``workers`` in flight. When a worker process dies the pool is
    rebuilt; the episodes that were in flight are re-run one at a time (so the culprit is known), and an
    episode whose process dies ``retries + 1`` times when run alone is recorded as ``sim_crash``."""
    import multiprocessing as mp

    ctx = mp.get_context(start_method)
    queue = list(todo)[::-1]       # pop() from the end keeps plan order
    suspects: list[dict] = []      # in flight when a worker died: re-run alone
    deaths: dict[tuple, int] = {}  # worker deaths of an episode run alone
    while queue or suspects:
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=init_args)
        inflight: dict = {}        # future -> (spec, ran alone)
        broken = False
        try:
            while True:
                while not broken and not any(sp.get("_suspect") for sp, _ in inflight.values()):
                    if suspects and not inflight:
                        spec = suspects.pop()
                    elif not suspects and queue and len(inflight) < workers:
                        spec = queue.pop()
                    else:
                        break
                    alone = not inflight and (spec.get("_suspect", False) or workers == 1)
                    try:
                        fut = pool.submit(_run_spec, _clean_spec(spec), strip_for(spec))
                    except BrokenProcessPool:   # a worker died since the last wait: the in-flight futures say who
                        (suspects if spec.get("_suspect") else queue).append(spec)
                        broken = True
                        break
                    inflight[fut] = (spec, alone)
                if not inflight:
                    break
                done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
                for fut in done:
                    spec, alone = inflight.pop(fut)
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
                    log.append(rec)
                    on_record(rec)
                    bar.update(1)
                if broken and not inflight:
                    break
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _clean_spec(spec: dict) -> dict:
    return {k: v for k, v in spec.items() if not k.startswith("_")}


def evaluate(policy_spec, suite: str = "rlbench", tasks=None, perturbations=None, episodes: int = 25,
             repeats: int = 4, workers: int = 2, out_dir: str | Path = "eval", *, max_actions: int = 25,
             image_size: int = 128, cameras=None, render: str = "auto", strip_episodes=(), retries: int = 1,
             start_method: str = "spawn", progress: bool = True, limit: int | None = None,
             policy_kwargs: dict | None = None, ddof: int = 1, extra_manifest: dict | None = None,
             split: str = "test", train_first_seed: int = 0) -> dict:
    """Run (or resume) an evaluation and return its summary dict.

    ``policy_spec``: 'oracle' | 'random' | a checkpoint directory | 'module:factory' (see ``load_policy``);
    with ``workers=0`` a Policy object also works. ``suite``: 'rlbench' or 'colosseum'. ``tasks``: names (default:
    every available task). ``perturbations``: settings for the colosseum suite (default: 'none', the 12 factors
    and 'all_factors'); for rlbench the default is 'none'. ``render``: 'auto' (render cameras only if the policy
    needs observations: the oracle does not), 'always' or 'never'. ``strip_episodes``: selectors of episodes
    to save as PNG strips (see ``wants_strip``). ``limit``: run at most this many new episodes, then stop
    (the summary covers what is recorded). Writes out_dir/episodes.jsonl, summary.json, manifest.json.
    """
    from tgm.core.io import atomic_write_json, hash_obj, sha256_file, write_manifest
    from tgm.sim.tasks import available_tasks, check_tasks

    t_start = time.perf_counter()
    if render not in ("auto", "always", "never"):
        raise EvaluationError("render must be 'auto', 'always' or 'never'")
    if start_method not in ("spawn", "forkserver"):
        raise EvaluationError("start_method must be 'spawn' or 'forkserver'")
    if episodes < 1 or repeats < 1:
        raise EvaluationError("episodes and repeats must be at least 1")
    settings = resolve_settings(suite, perturbations)
    tasks = check_tasks(tasks) if tasks else available_tasks()
    missing = [t for t in tasks if t not in available_tasks()]
    if missing:
        raise EvaluationError(f"task(s) {missing} have no module yet; available: {available_tasks()}")
    for sel in strip_episodes or ():
        wants_strip({"task": "", "setting": "", "repeat": 0, "episode": 0}, [sel])   # validates selectors
    in_process = workers <= 0
    if not in_process and not isinstance(policy_spec, (str, Path)):
        raise EvaluationError("worker processes need a policy spec string (oracle, random, a checkpoint "
                              "directory or module:factory); pass workers=0 to evaluate a policy object")
    if not in_process:
        # fail fast with the loader's own message rather than as broken worker pools
        from tgm.evaluate.policies import load_policy

        load_policy(policy_spec, **(policy_kwargs or {}))
    policy_label = str(policy_spec) if isinstance(policy_spec, (str, Path)) else type(policy_spec).__name__
    if isinstance(policy_spec, (str, Path)) and Path(policy_spec).is_dir():
        policy_label = str(Path(policy_spec).resolve())

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run_info = {"policy": policy_label, "policy_kwargs": json.loads(json.dumps(policy_kwargs or {}, default=str)),
                "suite": suite, "split": split, "max_actions": max_actions, "image_size": image_size,
                "cameras": list(cameras) if cameras else None}
    run_path = out / "run.json"
    if run_path.exists():
        prev = json.loads(run_path.read_text())
        clash = {k: (prev.get(k), v) for k, v in run_info.items() if prev.get(k) != v}
        if clash:
            raise EvaluationError(f"{out} holds an evaluation with different settings {clash}; "
                                  "use another --out folder")
    else:
        atomic_write_json(run_path, run_info)

    specs, skipped = plan_episodes(suite, tasks, settings, episodes, repeats, split, train_first_seed)
    log = RecordLog(out / "episodes.jsonl")
    existing = log.load(repair=True)
    done = {record_key(r) for r in existing}
    todo = [s for s in specs if record_key(s) not in done]
    if limit is not None:
        todo = todo[: max(0, int(limit))]
    strip_dir = out / "strips"

    def strip_for(spec):
        if not wants_strip(spec, strip_episodes):
            return None
        return str(strip_dir / f"{spec['suite']}_{spec['task']}_{spec['setting']}_r{spec['repeat']}"
                               f"_e{spec['episode']}_s{spec['seed']}.png")

    new_records: list[dict] = []
    env_kwargs = {"image_size": image_size, "cameras": list(cameras) if cameras else None,
                  "max_actions": max_actions}
    init_args = (policy_spec, policy_kwargs or {}, env_kwargs, render, retries)
    n_planned = len(specs)
    bar = _progress(n_planned, n_planned - len([s for s in specs if record_key(s) not in done]),
                    progress, f"eval {policy_label} [{suite}]")
    try:
        if todo:
            if in_process:
                _run_in_process(todo, strip_for, log, bar, init_args, new_records.append)
            else:
                _run_pool(todo, strip_for, log, bar, init_args, new_records.append, min(workers, len(todo)),
                          start_method, retries)
    finally:
        bar.close()

    planned = {record_key(s) for s in specs}
    records = [r for r in existing + new_records if record_key(r) in planned]
    summary = stats.summarize(records, ddof=ddof)
    summary.update({
        "policy": policy_label, "suite": suite, "planned_tasks": tasks, "planned_settings": settings,
        "episodes_per_repeat": episodes, "repeats": repeats, "max_actions": max_actions,
        "planned_episodes": n_planned, "recorded_episodes": len(records),
        "complete": len(records) == n_planned, "skipped": skipped,
        "sim_crashes": sum(1 for r in records if r.get("failure_cause") == "sim_crash"),
        "new_episodes": len(new_records), "resumed_episodes": len(records) - len(new_records),
        "wall_time_s": round(time.perf_counter() - t_start, 3), "workers": workers,
        "rendered": _rendered(records),
    })
    atomic_write_json(out / "summary.json", summary)
    manifest = {
        "stage": "evaluate", "policy": policy_label, "suite": suite, "tasks": tasks, "settings": settings,
        "episodes": episodes, "repeats": repeats, "max_actions": max_actions, "image_size": image_size,
        "config_hash": hash_obj([policy_label, suite, tasks, settings, episodes, repeats, max_actions,
                                 image_size, env_kwargs["cameras"]]),
        "inputs": _policy_inputs(policy_spec),
        "outputs": {"episodes.jsonl": sha256_file(log.path) if log.path.exists() else None,
                    "summary.json": sha256_file(out / "summary.json")},
        "figures": {"overall_mean": summary["overall"]["mean"], "overall_std": summary["overall"]["std"],
                    **({"perturbed_average": summary["perturbed_average"]["mean"]}
                       if "perturbed_average" in summary else {}),
                    **{f"setting/{k}": v["mean"] for k, v in summary["settings"].items()}},
        "complete": summary["complete"], "recorded_episodes": len(records), "planned_episodes": n_planned,
        "skipped": skipped, "sim_crashes": summary["sim_crashes"], "wall_time_s": summary["wall_time_s"],
        **(extra_manifest or {}),
    }
    write_manifest(out, manifest)
    return summary


def _rendered(records) -> bool | None:
    flags = {r.get("rendered") for r in records if r.get("rendered") is not None}
    return None if not flags else (True if flags == {True} else (False if flags == {False} else "mixed"))


def _policy_inputs(policy_spec) -> dict:
    """Content hash of a checkpoint directory's manifest (or files), so lineage names the evaluated weights."""
    from tgm.core.io import hash_obj, read_manifest, sha256_file

    if not isinstance(policy_spec, (str, Path)):
        return {}
    p = Path(policy_spec)
    if not p.is_dir():
        return {}
    man = read_manifest(p)
    if man and man.get("content_hash"):
        return {"checkpoint": str(p), "content_hash": man["content_hash"]}
    files = sorted(f for f in p.rglob("*") if f.is_file())[:200]
    return {"checkpoint": str(p), "content_hash": hash_obj({str(f.relative_to(p)): sha256_file(f) for f in files})}


def evaluate_from_config(policy_spec, cfg, suite: str, out_dir: str | Path, *, tasks=None, perturbations=None,
                         progress: bool = True, **overrides) -> dict:
    """``evaluate`` with the settings of an ``ExperimentConfig`` (``cfg.eval`` and ``cfg.sim``). For the
    rlbench suite the perturbations are ignored; for colosseum they default to ``cfg.eval.perturbations`` and the
    episodes to ``cfg.eval.colosseum_episodes`` (when set)."""
    ev = cfg.eval
    episodes = ev.colosseum_episodes if suite == "colosseum" and ev.colosseum_episodes else ev.episodes
    kw = dict(episodes=episodes, repeats=ev.repeats, workers=ev.workers, max_actions=ev.max_actions,
              image_size=cfg.sim.image_size, cameras=cfg.sim.cameras, render=ev.render,
              strip_episodes=ev.strip_episodes, retries=ev.retries, start_method=ev.start_method, progress=progress)
    kw.update(overrides)
    tasks = tasks or ev.tasks or cfg.demos.tasks
    perts = None if suite == "rlbench" else (perturbations or ev.perturbations)
    return evaluate(policy_spec, suite, tasks, perts, out_dir=out_dir, **kw)
