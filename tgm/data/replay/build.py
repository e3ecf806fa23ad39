"""Building a replay folder from a demo store (conventional or optimized sampling), its manifest and summary."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tgm.config import ReplayConfig
from tgm.core.io import hash_obj, sha256_file, write_manifest
from tgm.core.types import Checkers
from tgm.data.cleaning import CLEANING_COUNTS, KeyframePlan, clean_keyframes, motion_saliency_filter
from tgm.data.episodes import CorruptEpisodeError, EpisodeStore
from tgm.data.replay.format import FORMAT_VERSION, resolve_layout
from tgm.data.replay.writer import ReplayWriter
from tgm.data.sampling import conventional_count, conventional_samples, optimized_count, optimized_samples

HIST_BINS = 10  # normalised temporal histogram: target keyframe index / number of keyframes, in tenths


class ReplayBuildError(RuntimeError):
    """The demo folder cannot be turned into a replay (missing folder or index, no usable episode)."""



def _check_episode(ep, name: str) -> None:
    t = ep.num_frames
    problems = []
    if ep.rgb.ndim != 5 or ep.depth.ndim != 4 or ep.rgb.shape[:4] != ep.depth.shape:
        problems.append(f"rgb {ep.rgb.shape} / depth {ep.depth.shape} do not agree")
    if ep.extrinsics.shape[:2] != (t, ep.rgb.shape[1] if ep.rgb.ndim == 5 else -1):
        problems.append(f"extrinsics {ep.extrinsics.shape} for {t} frames")
    if ep.gripper_pose.shape != (t, 7):
        problems.append(f"gripper_pose {ep.gripper_pose.shape}")
    k = np.asarray(ep.keyframes)
    if k.size == 0:
        problems.append("no keyframes")
    elif np.any(np.diff(k) <= 0) or k[0] < 0 or k[-1] > t - 1:
        problems.append(f"keyframes {k.tolist()} not strictly increasing within 0..{t - 1}")
    if np.asarray(ep.keyframe_actions).shape != (k.size, 8):
        problems.append(f"keyframe_actions {np.asarray(ep.keyframe_actions).shape} for {k.size} keyframes")
    if problems:
        raise CorruptEpisodeError(f"episode {name} is inconsistent: " + "; ".join(problems))


def _resolve_checkers(checkers, ep) -> Checkers:
    if checkers is None:
        return Checkers()
    if isinstance(checkers, Checkers):
        return checkers
    if isinstance(checkers, dict):
        return Checkers(**checkers)
    if callable(checkers):  # factory: episode -> Checkers (scene-dependent collision checks)
        return _resolve_checkers(checkers(ep), ep)
    raise TypeError(f"checkers must be None, a Checkers, a dict or a callable(episode), got {type(checkers)}")


def _sim_checkers(env_options: dict | None):
    """The simulator's checker factory (``tgm.sim.checks.scene_checkers``) with the run's environment options."""
    from tgm.sim.checks import scene_checkers

    def factory(ep):
        return scene_checkers(ep, env_options=env_options)

    factory.__qualname__ = factory.__name__ = "scene_checkers"
    return factory


def _merge_reports(agg: dict, episode: str, reports: list[dict]) -> None:
    for r in reports:
        a = agg.setdefault(r["remedy"], {"status": Counter(), "num_changed": 0, "episodes_changed": 0,
                                         "check_seconds": 0.0, "per_episode": {}})
        a["status"][r["status"]] += 1
        a["num_changed"] += r["num_changed"]
        a["check_seconds"] += float(r.get("seconds", 0.0))
        for k in CLEANING_COUNTS:
            if k in r:
                a[k] = a.get(k, 0) + r[k]
        if r["num_changed"]:
            a["episodes_changed"] += 1
            entry = {k: v for k, v in r.items() if k not in ("remedy", "status", "seconds")}
            if len(entry.get("changes", [])) > 20:
                entry["changes"] = entry["changes"][:20] + [f"... {len(r['changes']) - 20} more"]
            a["per_episode"][episode] = entry


def _dir_bytes(root: Path) -> tuple[int, list[dict]]:
    files, total = [], 0
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "manifest.json":
            n = p.stat().st_size
            total += n
            files.append({"path": str(p.relative_to(root)), "bytes": n, "sha256": sha256_file(p)[:16]})
    return total, files


def _normalised_hist(target: np.ndarray, num: np.ndarray) -> list[int]:
    if target.size == 0:
        return [0] * HIST_BINS
    b = np.minimum(((target + 0.5) / np.maximum(num, 1) * HIST_BINS).astype(int), HIST_BINS - 1)
    return np.bincount(b, minlength=HIST_BINS).astype(int).tolist()


def open_demos(demos_dir: Path) -> tuple[EpisodeStore, list[dict]]:
    """The demo store and its successful episodes, every listed file present (checked before any work)."""
    if not demos_dir.is_dir():
        raise ReplayBuildError(f"demo folder {demos_dir} does not exist")
    store = EpisodeStore(demos_dir)
    if not store.index_path.exists():
        raise ReplayBuildError(f"demo folder {demos_dir} has no {store.index_path.name}")
    entries = store.entries()
    if not entries:
        raise ReplayBuildError(f"demo folder {demos_dir} lists no successful episode")
    for e in entries:
        if not (demos_dir / e["file"]).exists():
            raise CorruptEpisodeError(f"episode file missing: {demos_dir / e['file']} (listed in "
                                      f"{store.index_path})")
    return store, entries


def resolve_checkers(checkers, cfg: ReplayConfig, sim_options: dict | None):
    """(the checkers the remedies query, whether they are the simulator's): ``checkers`` None takes
    ``cfg.checkers``; "sim" is the simulator's factory (``_sim_checkers``) with ``sim_options``, "none" none; a
    ``Checkers``, a dict of its fields or a callable ``episode -> Checkers`` as given (``_resolve_checkers``)."""
    if checkers is None and getattr(cfg, "checkers", "none") == "sim":
        checkers = "sim"
    uses_sim = isinstance(checkers, str) and checkers == "sim" and cfg.clean
    if isinstance(checkers, str):
        if checkers not in ("sim", "none"):
            raise ValueError(f"checkers={checkers!r}: valid strings are 'sim' and 'none'")
        checkers = _sim_checkers(sim_options) if checkers == "sim" else None
    return checkers, uses_sim


class _Plans:
    """Each episode's keyframe plan and samples after cleaning, with what the remedies did (``cleaning``: per
    remedy; ``modified``: the plans they changed) and the closed-form sample counts."""

    def __init__(self, cfg: ReplayConfig, checkers):
        self.cfg, self.checkers = cfg, checkers
        self.cleaning: dict = {}
        self.modified: dict[str, dict] = {}
        self.expected = {"conventional_closed_form": 0, "optimized_closed_form": 0}
        self.setup_seconds = 0.0

    def of(self, ep, name: str):
        """(plan, samples) of episode ``ep`` (file ``name``)."""
        cfg = self.cfg
        if cfg.clean:
            t0 = time.perf_counter()
            ep_checkers = _resolve_checkers(self.checkers, ep)
            self.setup_seconds += time.perf_counter() - t0
            plan, reports = clean_keyframes(ep, cfg.cleaning, ep_checkers)
        else:
            plan, reports = KeyframePlan.from_episode(ep), []
        frames = plan.frames.tolist()
        self.expected["conventional_closed_form"] += conventional_count(frames, cfg.demo_aug_every)
        self.expected["optimized_closed_form"] += optimized_count(frames, cfg.demo_aug_every)["total"]
        if cfg.strategy == "conventional":
            samples = conventional_samples(frames, ep.num_frames, cfg.demo_aug_every)
        else:
            kf, da = optimized_samples(frames, ep.num_frames, cfg.demo_aug_every)
            samples = kf + da
        if cfg.clean:
            t0 = time.perf_counter()
            samples, rep = motion_saliency_filter(samples, ep.gripper_pose[:, :3], plan.actions,
                                                  cfg.cleaning.motion_saliency)
            reports.append({**rep, "seconds": time.perf_counter() - t0})
        _merge_reports(self.cleaning, name, reports)
        if any(plan.sources[j] != "expert" or plan.modified[j] for j in range(len(plan))):
            self.modified[name] = plan.to_dict()
        return plan, samples


def build_replay(demos_dir, cfg: ReplayConfig, out_dir, checkers=None, sim_options: dict | None = None) -> dict:
    """Build a replay folder from the successful episodes of ``demos_dir``; return its manifest (JSON-able).

    ``checkers``: what the IK-retreat and via-point remedies query (``resolve_checkers``). ``sim_options``: the
    environment options the simulator's checkers rebuild scenes with (``tgm.sim.env.env_options(cfg.sim)``; None:
    the simulator's defaults). The manifest's ``cleaning.remedies.<remedy>`` reports ``num_changed`` and
    ``check_seconds`` (time spent in that remedy, its checker queries included); ``cleaning.checker_setup_seconds``
    is the time spent rebuilding the episodes' scenes for the checkers. Raises ``ReplayBuildError`` for a missing
    folder / index / empty store and ``CorruptEpisodeError`` naming the episode file for a missing, truncated or
    inconsistent episode.
    """
    t_start = time.perf_counter()
    demos_dir, out_dir = Path(demos_dir), Path(out_dir)
    store, entries = open_demos(demos_dir)
    layout = resolve_layout(cfg)
    checkers, uses_sim = resolve_checkers(checkers, cfg, sim_options)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".building", dir=out_dir.parent))
    try:
        writer = ReplayWriter(tmp, cfg, layout, cfg.strategy == "conventional")
        plans = _Plans(cfg, checkers)
        for entry in entries:
            name = entry["file"]
            ep = store.load(entry)  # CorruptEpisodeError names the file
            _check_episode(ep, name)
            writer.add_episode(ep, name, *plans.of(ep, name))
            del ep
        arrays, tables = writer.finish()
        nbytes, files = _dir_bytes(tmp)
        manifest = _manifest(cfg, ReplaySource(demos_dir, store, entries, checkers,
                                               sim_options if uses_sim else None),
                             arrays, tables, plans, nbytes, files)
        manifest["cleaning"]["checker_setup_seconds"] = round(plans.setup_seconds, 3)
        manifest["storage"] = writer.storage(arrays, tables)
        manifest["build_seconds"] = round(time.perf_counter() - t_start, 3)
        manifest["cloud_seconds"] = round(writer.cloud_seconds, 3)
        write_manifest(tmp, manifest)
        _replace_dir(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    manifest["path"] = str(out_dir)
    return manifest


def _replace_dir(tmp: Path, out_dir: Path) -> None:
    old = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}-{time.time_ns()}"
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _checker_names(checkers) -> dict | str | None:
    if checkers is None:
        return None
    if isinstance(checkers, Checkers):
        return {k: getattr(getattr(checkers, k), "__qualname__", repr(getattr(checkers, k)))
                if getattr(checkers, k) is not None else None for k in ("ik_feasible", "segment_collides")}
    return getattr(checkers, "__qualname__", type(checkers).__name__)


@dataclass(frozen=True)
class ReplaySource:
    """What a replay is built from: the demos (folder, store, episodes) and the checkers its remedies queried
    (``sim_options``: the scenes the simulator's checkers rebuilt, None when they are not the simulator's)."""
    demos_dir: Path
    store: EpisodeStore
    entries: list
    checkers: object
    sim_options: dict | None


def _manifest(cfg, src: ReplaySource, a: dict, tables: dict, plans: _Plans, nbytes: int, files: list) -> dict:
    kinds = tables["kinds"]
    tasks = tables["tasks"]
    n = int(a["kind"].shape[0])
    per_kind = {k: int(np.sum(a["kind"] == i)) for i, k in enumerate(kinds)}
    per_task = {t: int(np.sum(a["task"] == i)) for i, t in enumerate(tasks)}
    per_task_kind = {t: {k: int(np.sum((a["task"] == i) & (a["kind"] == ki))) for ki, k in enumerate(kinds)}
                     for i, t in enumerate(tasks)}
    target = a["target_keyframe"].astype(np.int64)
    size = int(target.max()) + 1 if n else 0
    hist = np.bincount(target, minlength=size).astype(int).tolist() if n else []
    hist_task = {t: np.bincount(target[a["task"] == i], minlength=size).astype(int).tolist()
                 for i, t in enumerate(tasks)}
    hist_kind = {k: np.bincount(target[a["kind"] == i], minlength=size).astype(int).tolist()
                 for i, k in enumerate(kinds)}
    pairs = a["episode"].astype(np.int64) * (1 << 40) + a["frame"].astype(np.int64) * (1 << 16) + target
    cleaning = {}
    for remedy, agg in plans.cleaning.items():
        cleaning[remedy] = {"status": dict(agg["status"]), "num_changed": agg["num_changed"],
                            "episodes_changed": agg["episodes_changed"],
                            "check_seconds": round(agg["check_seconds"], 3), "per_episode": agg["per_episode"],
                            **{k: agg[k] for k in CLEANING_COUNTS if k in agg}}
    demos_hash = src.store.content_hash()
    cfg_dump = cfg.model_dump(mode="json")
    ident = {"demos": demos_hash, "config": cfg_dump, "checkers": _checker_names(src.checkers),
             "format": FORMAT_VERSION}
    if src.sim_options is not None:      # the scenes the simulator's checkers rebuilt
        ident["sim_options"] = src.sim_options
    content_hash = hash_obj(ident)
    return {
        "stage": "replay",
        "format_version": FORMAT_VERSION,
        "strategy": cfg.strategy,
        "config": cfg_dump,
        "inputs": {"demos_dir": str(src.demos_dir), "demos_hash": demos_hash, "episodes": len(src.entries),
                   "checkers": _checker_names(src.checkers), "checker_env_options": src.sim_options},
        "content_hash": content_hash,
        "output_hash": hash_obj([f["sha256"] for f in files]),
        "bytes_on_disk": int(nbytes),
        "bytes_observations": int(sum(f["bytes"] for f in files if f["path"].startswith("obs"))),
        "num_samples": n,
        "num_observations": int(tables["num_observations"]),
        "num_unique_pairs": int(np.unique(pairs).size),
        "counts_per_kind": per_kind,
        "counts_per_task": per_task,
        "counts_per_task_kind": per_task_kind,
        "temporal_histogram": hist,
        "temporal_histogram_by_kind": hist_kind,
        "temporal_histogram_by_task": hist_task,
        "temporal_histogram_normalized": _normalised_hist(target, a["num_targets"].astype(np.int64)),
        "closed_form_counts": plans.expected,
        "cleaning": {"enabled": bool(cfg.clean), "remedies": cleaning, "modified_plans": plans.modified},
        "files": files,
    }



def replay_summary(manifest: dict) -> dict:
    """The short JSON summary a CLI prints after a build."""
    keys = ("path", "strategy", "bytes_on_disk", "num_samples", "num_observations", "num_unique_pairs",
            "counts_per_kind", "counts_per_task", "temporal_histogram", "build_seconds", "content_hash")
    out = {k: manifest.get(k) for k in keys if k in manifest}
    cleaning = manifest.get("cleaning", {})
    # per remedy: what it changed (keyframes moved / inserted, samples removed), in how many episodes, how it ran
    # (applied / skipped and why, per episode) and the seconds it took, its checker queries included
    out["cleaning"] = {r: {"num_changed": v["num_changed"], "episodes_changed": v.get("episodes_changed", 0),
                           "status": v.get("status", {}), "check_seconds": v.get("check_seconds"),
                           **{k: v[k] for k in CLEANING_COUNTS if k in v}}
                       for r, v in cleaning.get("remedies", {}).items()}
    if "checker_setup_seconds" in cleaning:
        out["checker_setup_seconds"] = cleaning["checker_setup_seconds"]
    out["checkers"] = manifest.get("inputs", {}).get("checkers")
    if "cloud_seconds" in manifest:
        out["cloud_seconds"] = manifest["cloud_seconds"]
    if "storage" in manifest:
        out["observation_layout"] = manifest["storage"]["observation_layout"]
        out["observation_data_bytes_by_layout"] = manifest["storage"]["observation_data_bytes_by_layout"]
    return out
