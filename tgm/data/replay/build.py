"""Building a replay folder from a demo store (conventional or optimized sampling), its manifest and summary."""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from tgm.config import ReplayConfig
from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.io import (
    atomic_write_bytes,
    atomic_write_json,
    hash_obj,
    sha256_file,
    write_manifest,
)
from tgm.core.types import Checkers
from tgm.data.cleaning import CLEANING_COUNTS, KeyframePlan, clean_keyframes, motion_saliency_filter
from tgm.data.episodes import CorruptEpisodeError, EpisodeStore
from tgm.data.pointcloud import crop_mask
from tgm.data.replay.format import (
    FORMAT_VERSION,
    CompactChunkWriter,
    ImageChunkWriter,
    npz_bytes,
    resolve_layout,
    stored_columns,
)
from tgm.data.replay.observations import camera_images, observation_cloud
from tgm.data.sampling import (
    KINDS,
    conventional_count,
    conventional_samples,
    optimized_count,
    optimized_samples,
)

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


def build_replay(demos_dir, cfg: ReplayConfig, out_dir, checkers=None, sim_options: dict | None = None) -> dict:
    """Build a replay folder from the successful episodes of ``demos_dir``; return its manifest (JSON-able).

    ``checkers``: None (``cfg.checkers`` decides), a ``Checkers``, a dict of its fields, a callable
    ``episode -> Checkers`` (for scene-dependent collision checks), or "sim" / "none". ``sim_options``: the
    environment options the simulator's checkers rebuild scenes with (``tgm.sim.env.env_options(cfg.sim)``; None:
    the simulator's defaults). The manifest's ``cleaning.remedies.<remedy>`` reports ``num_changed`` and
    ``check_seconds`` (time spent in that remedy, its checker queries included); ``cleaning.checker_setup_seconds``
    is the time spent rebuilding the episodes' scenes for the checkers. Raises ``ReplayBuildError`` for a missing folder / index / empty store
    and ``CorruptEpisodeError`` naming the episode file for a missing, truncated or inconsistent episode.
    """
    t_start = time.perf_counter()
    demos_dir, out_dir = Path(demos_dir), Path(out_dir)
    if not demos_dir.is_dir():
        raise ReplayBuildError(f"demo folder {demos_dir} does not exist")
    store = EpisodeStore(demos_dir)
    if not store.index_path.exists():
        raise ReplayBuildError(f"demo folder {demos_dir} has no {store.index_path.name}")
    entries = store.entries()
    if not entries:
        raise ReplayBuildError(f"demo folder {demos_dir} lists no successful episode")
    for e in entries:  # fail fast, before any work, on files the index lists but the folder lacks
        if not (demos_dir / e["file"]).exists():
            raise CorruptEpisodeError(f"episode file missing: {demos_dir / e['file']} (listed in "
                                      f"{store.index_path})")
    conventional = cfg.strategy == "conventional"
    layout = resolve_layout(cfg)
    images = layout == "per_camera_images"
    if checkers is None and getattr(cfg, "checkers", "none") == "sim":
        checkers = "sim"
    uses_sim = isinstance(checkers, str) and checkers == "sim" and cfg.clean
    if isinstance(checkers, str):
        if checkers == "sim":
            checkers = _sim_checkers(sim_options)
        elif checkers == "none":
            checkers = None
        else:
            raise ValueError(f"checkers={checkers!r}: valid strings are 'sim' and 'none'")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".building", dir=out_dir.parent))
    try:
        if images:
            writer = ImageChunkWriter(tmp / "obs", cfg.chunk_size)
        else:
            writer = CompactChunkWriter(tmp / "obs", cfg.chunk_size, cfg.xyz_encoding)
        # data bytes of the written observations in each layout (the unwritten one computed, not written)
        xyz_item = 2  # int16 or float16
        layout_bytes = {"per_camera_images": 0, "compact": 0}
        cols: dict[str, list] = {k: [] for k in ("obs_index", "action", "kind", "task", "episode", "frame",
                                                 "target_keyframe", "num_targets", "gripper_pose", "gripper_open",
                                                 "instruction", "variation")}
        tasks: list[str] = []
        instructions: list[str] = []
        episodes: list[str] = []
        cleaning_agg: dict = {}
        plans: dict[str, dict] = {}
        expected = {"conventional_closed_form": 0, "optimized_closed_form": 0}
        t_clouds = t_setup = 0.0
        for entry in entries:
            name = entry["file"]
            ep = store.load(entry)  # CorruptEpisodeError names the file
            _check_episode(ep, name)
            e_idx = len(episodes)
            episodes.append(name)
            if ep.task not in tasks:
                tasks.append(ep.task)
            if ep.instruction not in instructions:
                instructions.append(ep.instruction)
            if cfg.clean:
                t0 = time.perf_counter()
                ep_checkers = _resolve_checkers(checkers, ep)
                t_setup += time.perf_counter() - t0
                plan, reports = clean_keyframes(ep, cfg.cleaning, ep_checkers)
            else:
                plan, reports = KeyframePlan.from_episode(ep), []
            frames = plan.frames.tolist()
            expected["conventional_closed_form"] += conventional_count(frames, cfg.demo_aug_every)
            expected["optimized_closed_form"] += optimized_count(frames, cfg.demo_aug_every)["total"]
            if conventional:
                samples = conventional_samples(frames, ep.num_frames, cfg.demo_aug_every)
            else:
                kf, da = optimized_samples(frames, ep.num_frames, cfg.demo_aug_every)
                samples = kf + da
            if cfg.clean:
                t0 = time.perf_counter()
                samples, rep = motion_saliency_filter(samples, ep.gripper_pose[:, :3], plan.actions,
                                                      cfg.cleaning.motion_saliency)
                reports.append({**rep, "seconds": time.perf_counter() - t0})
            _merge_reports(cleaning_agg, name, reports)
            if any(plan.sources[j] != "expert" or plan.modified[j] for j in range(len(plan))):
                plans[name] = plan.to_dict()
            clouds: dict[int, tuple] = {}
            obs_of_frame: dict[int, int] = {}
            for s in samples:
                if s.frame not in clouds:
                    t0 = time.perf_counter()
                    if images:
                        rgb_i, pcd_i, low_i = camera_images(ep, s.frame)
                        n_pts = min(int(crop_mask(pcd_i.transpose(0, 2, 3, 1).reshape(-1, 3)).sum()),
                                    cfg.max_points if cfg.max_points > 0 else 1 << 62)
                        clouds[s.frame] = ((rgb_i, pcd_i, low_i, e_idx, s.frame, name),
                                           (rgb_i.nbytes + pcd_i.nbytes + low_i.nbytes + 8, n_pts * (3 * xyz_item + 3)
                                            + 8))
                    else:
                        cloud = observation_cloud(ep, s.frame, cfg.max_points, cfg.seed, name)
                        c_, h_, w_ = ep.depth.shape[1:]
                        low_n = 1 + 7 + int(np.asarray(ep.joint_positions).reshape(ep.num_frames, -1).shape[1])
                        clouds[s.frame] = (cloud, (c_ * h_ * w_ * (3 + 12) + 4 * low_n + 8,
                                                   cloud[0].shape[0] * (3 * xyz_item + 3) + 8))
                    t_clouds += time.perf_counter() - t0
                payload, (b_img, b_cmp) = clouds[s.frame]
                if conventional or s.frame not in obs_of_frame:
                    oi = writer.add(*payload)
                    obs_of_frame[s.frame] = oi
                    layout_bytes["per_camera_images"] += b_img
                    layout_bytes["compact"] += b_cmp
                else:
                    oi = obs_of_frame[s.frame]
                cols["obs_index"].append(oi)
                cols["action"].append(plan.actions[s.target_keyframe])
                cols["kind"].append(KINDS.index(s.kind))
                cols["task"].append(tasks.index(ep.task))
                cols["episode"].append(e_idx)
                cols["frame"].append(s.frame)
                cols["target_keyframe"].append(s.target_keyframe)
                cols["num_targets"].append(len(plan))
                cols["gripper_pose"].append(ep.gripper_pose[s.frame])
                cols["gripper_open"].append(ep.gripper_open[s.frame])
                cols["instruction"].append(instructions.index(ep.instruction))
                cols["variation"].append(int(ep.variation))
            del ep, clouds
        if images:
            writer.close()
            image_shape = list(writer.shape[0]) if writer.shape else None
            low_dim = writer.shape[1] if writer.shape else None
        else:
            writer.flush()
            image_shape = low_dim = None
        arrays = {
            "obs_index": np.asarray(cols["obs_index"], np.int64),
            "action": np.asarray(cols["action"], np.float32).reshape(-1, 8),
            "kind": np.asarray(cols["kind"], np.uint8),
            "task": np.asarray(cols["task"], np.int16),
            "episode": np.asarray(cols["episode"], np.int32),
            "frame": np.asarray(cols["frame"], np.int32),
            "target_keyframe": np.asarray(cols["target_keyframe"], np.int16),
            "num_targets": np.asarray(cols["num_targets"], np.int16),
            "gripper_pose": np.asarray(cols["gripper_pose"], np.float32).reshape(-1, 7),
            "gripper_open": np.asarray(cols["gripper_open"], np.float32),
            "instruction": np.asarray(cols["instruction"], np.int32),
            "variation": np.asarray(cols["variation"], np.int32),
        }
        atomic_write_bytes(tmp / "samples.npz", npz_bytes(stored_columns(arrays)))
        tables = {"format_version": FORMAT_VERSION, "strategy": cfg.strategy, "kinds": list(KINDS),
                  "tasks": tasks, "episodes": episodes, "instructions": instructions,
                  "xyz_encoding": cfg.xyz_encoding, "bounds": list(SCENE_BOUNDS), "chunk_size": cfg.chunk_size,
                  "num_observations": writer.count, "num_chunks": writer.chunks,
                  "observation_layout": layout, "image_shape": image_shape, "low_dim": low_dim,
                  "max_points": cfg.max_points, "seed": cfg.seed}
        atomic_write_json(tmp / "tables.json", tables)
        nbytes, files = _dir_bytes(tmp)
        manifest = _manifest(cfg, demos_dir, store, entries, arrays, tables, cleaning_agg, plans, expected,
                             nbytes, files, checkers, sim_options if uses_sim else None)
        manifest["cleaning"]["checker_setup_seconds"] = round(t_setup, 3)
        manifest["storage"] = {
            "observation_layout": layout,
            "compressed": False,
            "note": ("uncompressed memory-mappable .npy chunks; per_camera_images = for every stored observation "
                     "and camera the RGB image uint8 [3,H,W] and the uncropped world-xyz point-cloud image "
                     "float32 [3,H,W] plus low-dim state, as YARR's UniformReplayBuffer keeps them for PerAct / "
                     "RVT-2 (no compression there either); compact = the fused cloud cropped to the scene bounds "
                     "and subsampled to max_points, xyz int16/float16 + rgb uint8"),
            "image_shape_per_camera_chw": None if image_shape is None else [image_shape[1], image_shape[2],
                                                                            image_shape[3]],
            "cameras": None if image_shape is None else image_shape[0],
            "observations_written": int(writer.count),
            "unique_observation_frames": int(np.unique(arrays["episode"].astype(np.int64) * (1 << 32)
                                                       + arrays["frame"]).size),
            # data bytes (no file headers) this replay's written observations take in each layout: the
            # written one equals bytes_observations up to headers; the other one is computed, not written
            "observation_data_bytes_by_layout": {k: int(v) for k, v in layout_bytes.items()},
        }
        manifest["build_seconds"] = round(time.perf_counter() - t_start, 3)
        manifest["cloud_seconds"] = round(t_clouds, 3)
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


def _manifest(cfg, demos_dir, store, entries, a, tables, cleaning_agg, plans, expected, nbytes, files,
              checkers, sim_options: dict | None = None) -> dict:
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
    for remedy, agg in cleaning_agg.items():
        cleaning[remedy] = {"status": dict(agg["status"]), "num_changed": agg["num_changed"],
                            "episodes_changed": agg["episodes_changed"],
                            "check_seconds": round(agg["check_seconds"], 3), "per_episode": agg["per_episode"],
                            **{k: agg[k] for k in CLEANING_COUNTS if k in agg}}
    demos_hash = store.content_hash()
    cfg_dump = cfg.model_dump(mode="json")
    ident = {"demos": demos_hash, "config": cfg_dump, "checkers": _checker_names(checkers), "format": FORMAT_VERSION}
    if sim_options is not None:      # the scenes the simulator's checkers rebuilt
        ident["sim_options"] = sim_options
    content_hash = hash_obj(ident)
    return {
        "stage": "replay",
        "format_version": FORMAT_VERSION,
        "strategy": cfg.strategy,
        "config": cfg_dump,
        "inputs": {"demos_dir": str(demos_dir), "demos_hash": demos_hash, "episodes": len(entries),
                   "checkers": _checker_names(checkers), "checker_env_options": sim_options},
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
        "closed_form_counts": expected,
        "cleaning": {"enabled": bool(cfg.clean), "remedies": cleaning, "modified_plans": plans},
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
