"""Evaluation suites: ``evaluate``, the resumable, parallel run behind ``tgm eval``, and its config form.

The episodes are planned by ``tgm.evaluate.plan`` (RLBench-style test seeds, COLOSSEUM-style perturbation
settings, at most ``max_actions`` keyframe actions each) and run by ``tgm.evaluate.pool`` (worker processes with
crash recovery, or this process for ``workers=0``).

Output folder: ``episodes.jsonl`` (``tgm.evaluate.records.RecordLog``: one record per line, flushed and fsynced
per episode), ``summary.json``, ``manifest.json``, ``run.json`` (what the folder is for: the policy, its weights'
digest and the suite, checked on resume) and ``strips/`` (PNG strips of chosen episodes). Rerunning into the same
folder skips episodes already recorded, keyed by (suite, task, setting, repeat, seed); a truncated last line (an
interrupted write) is discarded.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from tgm.config import EvalConfig, SimConfig
from tgm.evaluate import stats
from tgm.evaluate.plan import (
    EvaluationError,
    check_split,
    plan_episodes,
    record_key,
    resolve_settings,
    wants_strip,
)
from tgm.evaluate.pool import CrashRecoveringPool, run_in_process
from tgm.evaluate.records import RecordLog


def _progress(total: int, initial: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, desc=desc, unit="ep", dynamic_ncols=True,
                file=sys.stderr)


_EVAL, _SIM = EvalConfig(), SimConfig()   # the defaults' one home: tgm.config


def evaluate(policy_spec, suite: str = "rlbench", tasks=None, perturbations=None, episodes: int = _EVAL.episodes,
             repeats: int = _EVAL.repeats, workers: int = _EVAL.workers, out_dir: str | Path = "eval", *,
             max_actions: int = _EVAL.max_actions, image_size: int = _SIM.image_size, cameras=None,
             control_hz: float = _SIM.control_hz, physics_hz: float = _SIM.physics_hz,
             ik_iterations: int = _SIM.ik_iterations, render: str = _EVAL.render, strip_episodes=(),
             retries: int = _EVAL.retries, start_method: str = _EVAL.start_method, progress: bool = True,
             limit: int | None = None,
             policy_kwargs: dict | None = None, ddof: int = 1, extra_manifest: dict | None = None,
             split: str = "test", train_first_seed: int = 0, episode_timeout_s: float | None = None) -> dict:
    """Run (or resume) an evaluation and return its summary dict.

    ``policy_spec``: 'oracle' | 'random' | a checkpoint directory | 'module:factory' (see ``load_policy``);
    with ``workers=0`` a Policy object also works. ``suite``: 'rlbench' or 'colosseum'. ``tasks``: names (default:
    every available task). ``perturbations``: settings for the colosseum suite (default: 'none', the 12 factors
    and 'all_factors'); for rlbench the default is 'none'. ``render``: 'auto' (render cameras only if the policy
    needs observations: the oracle does not), 'always' or 'never'. ``strip_episodes``: selectors of episodes
    to save as PNG strips (see ``wants_strip``). ``limit``: run at most this many new episodes, then stop
    (the summary covers what is recorded). ``split``: the seed range, 'test' (the reported tables), 'val'
    (recipe choices) or 'train' (the demos' seeds from ``train_first_seed``; ``tgm.sim.seeds``).
    ``episode_timeout_s``: an episode running longer is killed with its worker and recorded as ``sim_hang``
    (default ``default_episode_timeout(max_actions)``; worker processes only). Writes
    out_dir/episodes.jsonl, summary.json, manifest.json.
    """
    from tgm.sim.tasks import TASK_NAMES, check_tasks

    t_start = time.perf_counter()
    _check_options(split, render, start_method, episodes, repeats, strip_episodes)
    settings = resolve_settings(suite, perturbations)
    tasks = check_tasks(tasks) if tasks else list(TASK_NAMES)
    policy_label = _policy_label(policy_spec, workers, policy_kwargs)
    out = Path(out_dir)
    _claim_folder(out, {"policy": policy_label, "policy_weights": _policy_weights(policy_spec),
                        "policy_kwargs": json.loads(json.dumps(policy_kwargs or {}, default=str)),
                        "suite": suite, "split": split, "max_actions": max_actions, "image_size": image_size,
                        "cameras": list(cameras) if cameras else None})

    specs, skipped = plan_episodes(suite, tasks, settings, episodes, repeats, split, train_first_seed)
    log = RecordLog(out / "episodes.jsonl")
    existing = log.load(repair=True)
    done = {record_key(r) for r in existing}
    missing = [s for s in specs if record_key(s) not in done]
    todo = missing if limit is None else missing[: max(0, int(limit))]
    env_kwargs = {"image_size": image_size, "cameras": list(cameras) if cameras else None,
                  "control_hz": control_hz, "physics_hz": physics_hz, "ik_iterations": ik_iterations,
                  "max_actions": max_actions}
    init_args = (policy_spec, policy_kwargs or {}, env_kwargs, render, retries)
    bar = _progress(len(specs), len(specs) - len(missing), progress, f"eval {policy_label} [{suite}]")
    new_records = _run_episodes(todo, log, bar, init_args, out / "strips", strip_episodes, workers, start_method,
                                retries, episode_timeout_s or default_episode_timeout(max_actions))

    planned = {record_key(s) for s in specs}
    records = [r for r in existing + new_records if record_key(r) in planned]
    summary = stats.summarize(records, ddof=ddof)
    summary.update({
        "policy": policy_label, "suite": suite, "split": split, "planned_tasks": tasks,
        "planned_settings": settings,
        "episodes_per_repeat": episodes, "repeats": repeats, "max_actions": max_actions,
        "planned_episodes": len(specs), "recorded_episodes": len(records),
        "complete": len(records) == len(specs), "skipped": skipped,
        "sim_crashes": sum(1 for r in records if r.get("failure_cause") == "sim_crash"),
        "sim_hangs": sum(1 for r in records if r.get("failure_cause") == "sim_hang"),
        "new_episodes": len(new_records), "resumed_episodes": len(records) - len(new_records),
        "wall_time_s": round(time.perf_counter() - t_start, 3), "workers": workers,
        "rendered": _rendered(records),
    })
    _write_outputs(out, log, summary, policy_spec, policy_label, tasks, settings, env_kwargs, extra_manifest)
    return summary


def _check_options(split, render, start_method, episodes, repeats, strip_episodes) -> None:
    check_split(split)
    if render not in ("auto", "always", "never"):
        raise EvaluationError("render must be 'auto', 'always' or 'never'")
    if start_method not in ("spawn", "forkserver"):
        raise EvaluationError("start_method must be 'spawn' or 'forkserver'")
    if episodes < 1 or repeats < 1:
        raise EvaluationError("episodes and repeats must be at least 1")
    for sel in strip_episodes or ():
        wants_strip({"task": "", "setting": "", "repeat": 0, "episode": 0}, [sel])   # validates selectors


def _policy_label(policy_spec, workers: int, policy_kwargs: dict | None) -> str:
    """The policy's name in the folder's records; worker processes need a spec string, and a spec that does not
    load fails here with the loader's own message rather than as broken worker pools."""
    if workers > 0:
        if not isinstance(policy_spec, (str, Path)):
            raise EvaluationError("worker processes need a policy spec string (oracle, random, a checkpoint "
                                  "directory or module:factory); pass workers=0 to evaluate a policy object")
        from tgm.evaluate.policies import load_policy

        load_policy(policy_spec, **(policy_kwargs or {}))
    if isinstance(policy_spec, (str, Path)):
        return str(Path(policy_spec).resolve()) if Path(policy_spec).is_dir() else str(policy_spec)
    return type(policy_spec).__name__


def _policy_weights(policy_spec) -> str | None:
    """A policy folder's weights digest, so that a folder retrained in place is not resumed as the same policy."""
    if not isinstance(policy_spec, (str, Path)) or not Path(policy_spec).is_dir():
        return None
    from tgm.model.policy_folder import weights_sha256

    return weights_sha256(policy_spec)


def _claim_folder(out: Path, run_info: dict) -> None:
    """``out``'s run.json: written on the first run, and a resume into a folder of other settings refused."""
    from tgm.core.io import atomic_write_json

    out.mkdir(parents=True, exist_ok=True)
    run_path = out / "run.json"
    if run_path.exists():
        prev = json.loads(run_path.read_text())
        clash = {k: (prev[k], v) for k, v in run_info.items() if k in prev and prev[k] != v}   # older: fewer keys
        if clash:
            raise EvaluationError(f"{out} holds an evaluation with different settings {clash}; "
                                  "use another --out folder")
    else:
        atomic_write_json(run_path, run_info)


def _run_episodes(todo, log, bar, init_args, strip_dir: Path, strip_episodes, workers: int, start_method: str,
                  retries: int, limit_s: float) -> list[dict]:
    """Run ``todo`` in this process (``workers <= 0``) or in worker processes, each record appended to ``log``
    as it comes; the new records."""
    def strip_for(spec):
        if not wants_strip(spec, strip_episodes):
            return None
        return str(strip_dir / f"{spec['suite']}_{spec['task']}_{spec['setting']}_r{spec['repeat']}"
                               f"_e{spec['episode']}_s{spec['seed']}.png")

    new_records: list[dict] = []

    def emit(rec):
        log.append(rec)
        new_records.append(rec)
        bar.update(1)

    try:
        if todo:
            if workers <= 0:
                run_in_process(todo, strip_for, emit, init_args)
            else:
                pool = CrashRecoveringPool(init_args, min(workers, len(todo)), start_method, retries, limit_s)
                pool.run(todo, strip_for, emit)
    finally:
        bar.close()
    return new_records


def _write_outputs(out: Path, log, summary: dict, policy_spec, policy_label: str, tasks, settings, env_kwargs,
                   extra_manifest: dict | None) -> None:
    from tgm.core.io import atomic_write_json, hash_obj, sha256_file, write_manifest

    atomic_write_json(out / "summary.json", summary)
    episodes, repeats = summary["episodes_per_repeat"], summary["repeats"]
    max_actions, image_size = summary["max_actions"], env_kwargs["image_size"]
    manifest = {
        "stage": "evaluate", "policy": policy_label, "suite": summary["suite"], "split": summary["split"],
        "tasks": tasks, "settings": settings,
        "episodes": episodes, "repeats": repeats, "max_actions": max_actions, "image_size": image_size,
        "config_hash": hash_obj([policy_label, summary["suite"], tasks, settings, episodes, repeats, max_actions,
                                 image_size, env_kwargs["cameras"]]),
        "inputs": _policy_inputs(policy_spec),
        "outputs": {"episodes.jsonl": sha256_file(log.path) if log.path.exists() else None,
                    "summary.json": sha256_file(out / "summary.json")},
        "figures": {"overall_mean": summary["overall"]["mean"], "overall_std": summary["overall"]["std"],
                    **({"perturbed_average": summary["perturbed_average"]["mean"]}
                       if "perturbed_average" in summary else {}),
                    **{f"setting/{k}": v["mean"] for k, v in summary["settings"].items()}},
        "complete": summary["complete"], "recorded_episodes": summary["recorded_episodes"],
        "planned_episodes": summary["planned_episodes"],
        "skipped": summary["skipped"], "sim_crashes": summary["sim_crashes"], "wall_time_s": summary["wall_time_s"],
        **(extra_manifest or {}),
    }
    write_manifest(out, manifest)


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


def default_episode_timeout(max_actions: int) -> float:
    """30 s per allowed action plus a minute for the worker to load the policy: a closed-loop action takes well
    under a second on a CPU, so only a hung simulator or policy reaches it."""
    return 30.0 * int(max_actions) + 60.0


def evaluate_from_config(policy_spec, cfg, suite: str, out_dir: str | Path, *, tasks=None, perturbations=None,
                         progress: bool = True, **overrides) -> dict:
    """``evaluate`` with the settings of an ``ExperimentConfig`` (``cfg.eval`` and ``cfg.sim``). For the
    rlbench suite the perturbations are ignored; for colosseum they default to ``cfg.eval.perturbations`` and the
    episodes to ``cfg.eval.colosseum_episodes`` (when set)."""
    from tgm.sim.env import env_options

    ev = cfg.eval
    episodes = ev.colosseum_episodes if suite == "colosseum" and ev.colosseum_episodes else ev.episodes
    kw = dict(episodes=episodes, repeats=ev.repeats, workers=ev.workers, max_actions=ev.max_actions,
              **env_options(cfg.sim), render=ev.render,
              strip_episodes=ev.strip_episodes, retries=ev.retries, start_method=ev.start_method, progress=progress,
              episode_timeout_s=ev.episode_timeout_s)
    kw.update(overrides)
    tasks = tasks or ev.tasks or cfg.demos.tasks
    perts = None if suite == "rlbench" else (perturbations or ev.perturbations)
    return evaluate(policy_spec, suite, tasks, perts, out_dir=out_dir, **kw)
