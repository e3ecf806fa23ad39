"""Replay store: build a replay folder from a demo store (conventional or optimized) and read it back.

Layout of a replay folder (every file written atomically; the folder itself is built under a temporary name
and renamed into place, so a half-built replay never shows up under ``out_dir``). Observations are stored in
one of two layouts (``ReplayConfig.observation_layout``; ``auto`` = per_camera_images for the conventional
strategy, compact for the optimized one), all chunks uncompressed, memory-mappable ``.npy``:

``compact`` (the fused cloud, cropped to the scene bounds and subsampled once, at build time)::

    obs/obs_00000.xyz.npy   int16 [M, 3] (quantised over SCENE_BOUNDS) or float16
    obs/obs_00000.rgb.npy   uint8 [M, 3]
    obs/obs_00000.off.npy   int64 [n + 1] point offsets of the chunk's n observations

``per_camera_images`` (what YARR's UniformReplayBuffer keeps for PerAct / RVT-2: per observation and camera the
RGB image and the uncropped world-xyz point-cloud image, plus the low-dim state; no compression)::

    obs/img_00000.rgb.npy   uint8   [n, C, 3, H, W]
    obs/img_00000.pcd.npy   float32 [n, C, 3, H, W] world xyz of every pixel (NaN where the depth is invalid)
    obs/img_00000.low.npy   float32 [n, D] gripper open, gripper pose (7), joint positions
    obs/index.npy           int32   [num_observations, 2] (episode index, frame) of each observation

and for both::

    samples.npz             per-sample columns (obs index, action, kind, task, episode, frame, ...)
    tables.json             string tables (tasks, episodes, instructions), the layout and the encoding
    manifest.json           tgm.core.io.write_manifest: bytes, counts, temporal histogram, cleaning reports, hashes

Conventional replays write one observation per sample (copies included: what the usual replay buffers store,
what the paper's 411 GB measures); optimized replays write each (episode, frame) observation once and samples
reference it. The reader returns the same sample dict for both layouts: the four cameras fused and cropped to
the scene bounds, then a seeded random subset of ``max_points`` (seeded by (cfg.seed, episode file, frame), so
copies are identical); the per-camera layout does the cropping and subsampling at read time.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import time
import zlib
from collections import Counter, OrderedDict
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
from tgm.data.cleaning import KeyframePlan, clean_keyframes, motion_saliency_filter
from tgm.data.episodes import CorruptEpisodeError, EpisodeStore
from tgm.data.pointcloud import crop_mask, depth_to_points, fuse_cameras, subsample
from tgm.data.sampling import (
    DEMO_AUG,
    KEYFRAME,
    KINDS,
    CyclicAlternatingSampler,
    TaskBalancedSampler,
    UniformSampler,
    conventional_count,
    conventional_samples,
    optimized_count,
    optimized_samples,
)

FORMAT_VERSION = 2  # 2: observation layouts (per_camera_images | compact)
HIST_BINS = 10  # normalised temporal histogram: target position / number of keyframes, in tenths
LAYOUTS = ("per_camera_images", "compact")
NPY_HEADER_BYTES = 128  # np.save header of a small-shape array (used only for the unwritten-layout estimate)


class ReplayBuildError(RuntimeError):
    """The demo folder cannot be turned into a replay (missing folder or index, no usable episode)."""


# ------------------------------------------------------------------------------------------------ encodings


def encode_xyz(xyz: np.ndarray, encoding: str, bounds=SCENE_BOUNDS) -> np.ndarray:
    if encoding == "float16":
        return xyz.astype(np.float16)
    if encoding != "int16":
        raise ValueError(f"unknown xyz encoding {encoding!r}")
    b = np.asarray(bounds, np.float64)
    n = (xyz.astype(np.float64) - b[:3]) / (b[3:] - b[:3])
    q = np.round(np.clip(n, 0.0, 1.0) * 65535.0) - 32768.0
    return q.astype(np.int16)


def decode_xyz(q: np.ndarray, encoding: str, bounds=SCENE_BOUNDS) -> np.ndarray:
    if encoding == "float16":
        return np.asarray(q, np.float32)
    b = np.asarray(bounds, np.float64)
    n = (np.asarray(q, np.float64) + 32768.0) / 65535.0
    return (n * (b[3:] - b[:3]) + b[:3]).astype(np.float32)


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def _npz_bytes(arrays: dict) -> bytes:
    """An uncompressed .npz with fixed member timestamps (np.savez stamps the wall clock: bytes would differ)."""
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, _npy_bytes(arrays[name]))
    return buf.getvalue()


class _ChunkWriter:
    def __init__(self, folder: Path, chunk_size: int, encoding: str):
        self.folder, self.chunk_size, self.encoding = folder, int(chunk_size), encoding
        self.folder.mkdir(parents=True, exist_ok=True)
        self.count, self._xyz, self._rgb = 0, [], []
        self.chunks = 0

    def add(self, xyz: np.ndarray, rgb: np.ndarray) -> int:
        self._xyz.append(encode_xyz(xyz, self.encoding))
        self._rgb.append(rgb.astype(np.uint8))
        self.count += 1
        if len(self._xyz) >= self.chunk_size:
            self.flush()
        return self.count - 1

    def flush(self) -> None:
        if not self._xyz:
            return
        sizes = [x.shape[0] for x in self._xyz]
        off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        dt = np.int16 if self.encoding == "int16" else np.float16
        xyz = np.concatenate(self._xyz).astype(dt) if off[-1] else np.zeros((0, 3), dt)
        rgb = np.concatenate(self._rgb) if off[-1] else np.zeros((0, 3), np.uint8)
        stem = self.folder / f"obs_{self.chunks:05d}"
        atomic_write_bytes(f"{stem}.xyz.npy", _npy_bytes(xyz))
        atomic_write_bytes(f"{stem}.rgb.npy", _npy_bytes(rgb))
        atomic_write_bytes(f"{stem}.off.npy", _npy_bytes(off))
        self.chunks += 1
        self._xyz, self._rgb = [], []


class _ImageChunkWriter:
    """Per-camera images (YARR-style): rgb uint8 [C,3,H,W], point-cloud image float32 [C,3,H,W], low-dim."""

    def __init__(self, folder: Path, chunk_size: int):
        self.folder, self.chunk_size = folder, int(chunk_size)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.count, self.chunks = 0, 0
        self._rgb, self._pcd, self._low, self.index = [], [], [], []
        self.shape: tuple | None = None

    def add(self, rgb: np.ndarray, pcd: np.ndarray, low: np.ndarray, episode: int, frame: int,
            episode_name: str = "") -> int:
        if self.shape is None:
            self.shape = (tuple(rgb.shape), int(low.shape[0]))
        elif (tuple(rgb.shape), int(low.shape[0])) != self.shape:
            raise CorruptEpisodeError(f"episode {episode_name}: camera images {rgb.shape} / low-dim "
                                      f"{low.shape} differ from the replay's {self.shape}")
        self._rgb.append(rgb)
        self._pcd.append(pcd)
        self._low.append(low)
        self.index.append((episode, frame))
        self.count += 1
        if len(self._rgb) >= self.chunk_size:
            self.flush()
        return self.count - 1

    def flush(self) -> None:
        if not self._rgb:
            return
        stem = self.folder / f"img_{self.chunks:05d}"
        atomic_write_bytes(f"{stem}.rgb.npy", _npy_bytes(np.stack(self._rgb).astype(np.uint8)))
        atomic_write_bytes(f"{stem}.pcd.npy", _npy_bytes(np.stack(self._pcd).astype(np.float32)))
        atomic_write_bytes(f"{stem}.low.npy", _npy_bytes(np.stack(self._low).astype(np.float32)))
        self.chunks += 1
        self._rgb, self._pcd, self._low = [], [], []

    def close(self) -> None:
        self.flush()
        atomic_write_bytes(self.folder / "index.npy",
                           _npy_bytes(np.asarray(self.index, np.int32).reshape(-1, 2)))


# ---------------------------------------------------------------------------------------------------- build


def _episode_seed(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def observation_cloud(ep, frame: int, max_points: int, seed: int, episode_name: str
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Fused, cropped, subsampled point cloud of one frame (deterministic in (seed, episode, frame))."""
    xyz, rgb = fuse_cameras(ep.rgb[frame], ep.depth[frame], ep.intrinsics, ep.extrinsics[frame], SCENE_BOUNDS)
    rng = np.random.default_rng([int(seed), _episode_seed(episode_name), int(frame)])
    return subsample(xyz, rgb, max_points, rng)


def resolve_layout(cfg: ReplayConfig) -> str:
    """The observation layout a config asks for (``auto``: per_camera_images for conventional, else compact)."""
    layout = getattr(cfg, "observation_layout", "auto")
    if layout == "auto":
        return "per_camera_images" if cfg.strategy == "conventional" else "compact"
    return layout


def camera_images(ep, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-camera observation of one frame as YARR stores it: rgb uint8 [C,3,H,W], point-cloud image
    float32 [C,3,H,W] (world xyz per pixel, uncropped; NaN where the depth is invalid) and the low-dim state
    float32 [1 + 7 + J] (gripper open, gripper pose, joint positions)."""
    rgb = np.asarray(ep.rgb[frame])                       # [C, H, W, 3]
    depth = np.asarray(ep.depth[frame])                   # [C, H, W]
    c, h, w = depth.shape
    pcd = np.stack([depth_to_points(depth[i], ep.intrinsics[i], ep.extrinsics[frame][i]).reshape(h, w, 3)
                    for i in range(c)])                   # [C, H, W, 3]
    low = np.concatenate([[ep.gripper_open[frame]], ep.gripper_pose[frame],
                          np.asarray(ep.joint_positions[frame]).reshape(-1)]).astype(np.float32)
    return (np.ascontiguousarray(rgb.transpose(0, 3, 1, 2)), np.ascontiguousarray(pcd.transpose(0, 3, 1, 2)),
            low)


def cloud_from_images(rgb_chw: np.ndarray, pcd_chw: np.ndarray, max_points: int, seed: int, episode_name: str,
                      frame: int, bounds=SCENE_BOUNDS) -> tuple[np.ndarray, np.ndarray]:
    """Fuse per-camera images into the sample's cloud exactly as ``observation_cloud`` does from the depth:
    camera order then row-major pixels, cropped to ``bounds``, the same seeded subset."""
    xyz = np.asarray(pcd_chw, np.float32).transpose(0, 2, 3, 1).reshape(-1, 3)
    col = np.asarray(rgb_chw, np.uint8).transpose(0, 2, 3, 1).reshape(-1, 3)
    m = crop_mask(xyz, bounds)
    rng = np.random.default_rng([int(seed), _episode_seed(episode_name), int(frame)])
    return subsample(xyz[m], col[m], max_points, rng)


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


def _merge_reports(agg: dict, episode: str, reports: list[dict]) -> None:
    for r in reports:
        a = agg.setdefault(r["remedy"], {"status": Counter(), "num_changed": 0, "episodes_changed": 0,
                                         "per_episode": {}})
        a["status"][r["status"]] += 1
        a["num_changed"] += r["num_changed"]
        if r["num_changed"]:
            a["episodes_changed"] += 1
            entry = {k: v for k, v in r.items() if k not in ("remedy", "status")}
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


def _normalised_hist(pos: np.ndarray, num: np.ndarray) -> list[int]:
    if pos.size == 0:
        return [0] * HIST_BINS
    b = np.minimum(((pos + 0.5) / np.maximum(num, 1) * HIST_BINS).astype(int), HIST_BINS - 1)
    return np.bincount(b, minlength=HIST_BINS).astype(int).tolist()


def build_replay(demos_dir, cfg: ReplayConfig, out_dir, checkers=None) -> dict:
    """Build a replay folder from the successful episodes of ``demos_dir``; return its manifest (JSON-able).

    ``checkers``: None, a ``Checkers``, a dict of its fields, or a callable ``episode -> Checkers`` (for
    scene-dependent collision checks). Raises ``ReplayBuildError`` for a missing folder / index / empty store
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
    if isinstance(checkers, str):
        if checkers == "sim":
            from tgm.sim.checks import scene_checkers
            checkers = scene_checkers
        elif checkers == "none":
            checkers = None
        else:
            raise ValueError(f"checkers={checkers!r}: valid strings are 'sim' and 'none'")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".building", dir=out_dir.parent))
    try:
        if images:
            writer = _ImageChunkWriter(tmp / "obs", cfg.chunk_size)
        else:
            writer = _ChunkWriter(tmp / "obs", cfg.chunk_size, cfg.xyz_encoding)
        # data bytes of the written observations in each layout (the unwritten one computed, not written)
        xyz_item = 2  # int16 or float16
        layout_bytes = {"per_camera_images": 0, "compact": 0}
        cols: dict[str, list] = {k: [] for k in ("obs_index", "action", "kind", "task", "episode", "frame",
                                                 "target_pos", "num_targets", "gripper_pose", "gripper_open",
                                                 "instruction", "variation")}
        tasks: list[str] = []
        instructions: list[str] = []
        episodes: list[str] = []
        cleaning_agg: dict = {}
        plans: dict[str, dict] = {}
        expected = {"conventional_closed_form": 0, "optimized_closed_form": 0}
        t_clouds = 0.0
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
                plan, reports = clean_keyframes(ep, cfg.cleaning, _resolve_checkers(checkers, ep))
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
                samples, rep = motion_saliency_filter(samples, ep.gripper_pose[:, :3], plan.actions,
                                                      cfg.cleaning.motion_saliency)
                reports.append(rep)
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
                cols["action"].append(plan.actions[s.target])
                cols["kind"].append(KINDS.index(s.kind))
                cols["task"].append(tasks.index(ep.task))
                cols["episode"].append(e_idx)
                cols["frame"].append(s.frame)
                cols["target_pos"].append(s.target)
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
            "target_pos": np.asarray(cols["target_pos"], np.int16),
            "num_targets": np.asarray(cols["num_targets"], np.int16),
            "gripper_pose": np.asarray(cols["gripper_pose"], np.float32).reshape(-1, 7),
            "gripper_open": np.asarray(cols["gripper_open"], np.float32),
            "instruction": np.asarray(cols["instruction"], np.int32),
            "variation": np.asarray(cols["variation"], np.int32),
        }
        atomic_write_bytes(tmp / "samples.npz", _npz_bytes(arrays))
        tables = {"format_version": FORMAT_VERSION, "strategy": cfg.strategy, "kinds": list(KINDS),
                  "tasks": tasks, "episodes": episodes, "instructions": instructions,
                  "xyz_encoding": cfg.xyz_encoding, "bounds": list(SCENE_BOUNDS), "chunk_size": cfg.chunk_size,
                  "num_observations": writer.count, "num_chunks": writer.chunks,
                  "observation_layout": layout, "image_shape": image_shape, "low_dim": low_dim,
                  "max_points": cfg.max_points, "seed": cfg.seed}
        atomic_write_json(tmp / "tables.json", tables)
        nbytes, files = _dir_bytes(tmp)
        manifest = _manifest(cfg, demos_dir, store, entries, arrays, tables, cleaning_agg, plans, expected,
                             nbytes, files, checkers)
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
              checkers) -> dict:
    kinds = tables["kinds"]
    tasks = tables["tasks"]
    n = int(a["kind"].shape[0])
    per_kind = {k: int(np.sum(a["kind"] == i)) for i, k in enumerate(kinds)}
    per_task = {t: int(np.sum(a["task"] == i)) for i, t in enumerate(tasks)}
    per_task_kind = {t: {k: int(np.sum((a["task"] == i) & (a["kind"] == ki))) for ki, k in enumerate(kinds)}
                     for i, t in enumerate(tasks)}
    pos = a["target_pos"].astype(np.int64)
    size = int(pos.max()) + 1 if n else 0
    hist = np.bincount(pos, minlength=size).astype(int).tolist() if n else []
    hist_task = {t: np.bincount(pos[a["task"] == i], minlength=size).astype(int).tolist() for i, t in enumerate(tasks)}
    hist_kind = {k: np.bincount(pos[a["kind"] == i], minlength=size).astype(int).tolist() for i, k in enumerate(kinds)}
    pairs = a["episode"].astype(np.int64) * (1 << 40) + a["frame"].astype(np.int64) * (1 << 16) + pos
    cleaning = {}
    for remedy, agg in cleaning_agg.items():
        cleaning[remedy] = {"status": dict(agg["status"]), "num_changed": agg["num_changed"],
                            "episodes_changed": agg["episodes_changed"], "per_episode": agg["per_episode"]}
    demos_hash = store.content_hash()
    cfg_dump = cfg.model_dump(mode="json")
    content_hash = hash_obj({"demos": demos_hash, "config": cfg_dump, "checkers": _checker_names(checkers),
                             "format": FORMAT_VERSION})
    return {
        "stage": "replay",
        "format_version": FORMAT_VERSION,
        "strategy": cfg.strategy,
        "config": cfg_dump,
        "inputs": {"demos_dir": str(demos_dir), "demos_hash": demos_hash, "episodes": len(entries),
                   "checkers": _checker_names(checkers)},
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
        "temporal_histogram_normalized": _normalised_hist(pos, a["num_targets"].astype(np.int64)),
        "closed_form_counts": expected,
        "cleaning": {"enabled": bool(cfg.clean), "remedies": cleaning, "modified_plans": plans},
        "files": files,
    }


# ---------------------------------------------------------------------------------------------------- reader


class ReplayBuffer:
    """Read a replay folder: ``len``, ``buf[i]`` -> sample dict, pools by kind and the matching sampler."""

    def __init__(self, root, max_open_chunks: int = 64):
        self.root = Path(root)
        mpath = self.root / "manifest.json"
        if not mpath.exists():
            raise FileNotFoundError(f"{self.root} is not a replay folder (no manifest.json)")
        self.manifest = json.loads(mpath.read_text())
        self.tables = json.loads((self.root / "tables.json").read_text())
        with np.load(self.root / "samples.npz", allow_pickle=False) as z:
            self.columns = {k: z[k] for k in z.files}
        self.strategy = self.tables["strategy"]
        self.encoding = self.tables["xyz_encoding"]
        self.bounds = tuple(self.tables["bounds"])
        self.chunk_size = int(self.tables["chunk_size"])
        self.layout = self.tables.get("observation_layout", "compact")
        if self.layout not in LAYOUTS:
            raise ValueError(f"{self.root}: unknown observation layout {self.layout!r}")
        cfg = self.manifest.get("config", {})
        self.max_points = int(self.tables.get("max_points", cfg.get("max_points", 0)))
        self.seed = int(self.tables.get("seed", cfg.get("seed", 0)))
        self.max_open_chunks = max_open_chunks
        self._chunks: OrderedDict = OrderedDict()
        self._obs_index = None

    def __getstate__(self):  # picklable for DataLoader workers: memory maps reopen lazily
        d = dict(self.__dict__)
        d["_chunks"] = OrderedDict()
        d["_obs_index"] = None
        return d

    def __len__(self) -> int:
        return int(self.columns["kind"].shape[0])

    def _chunk(self, c: int):
        if c in self._chunks:
            self._chunks.move_to_end(c)
            return self._chunks[c]
        if self.layout == "compact":
            stem, parts = self.root / "obs" / f"obs_{c:05d}", ("xyz", "rgb", "off")
        else:
            stem, parts = self.root / "obs" / f"img_{c:05d}", ("rgb", "pcd", "low")
        arrs = tuple(np.load(f"{stem}.{part}.npy", mmap_mode="r", allow_pickle=False) for part in parts)
        self._chunks[c] = arrs
        while len(self._chunks) > self.max_open_chunks:
            self._chunks.popitem(last=False)
        return arrs

    def camera_images(self, obs_index: int) -> dict:
        """The stored per-camera images of an observation (per_camera_images layout only): rgb uint8
        [C,3,H,W], pcd float32 [C,3,H,W] (world xyz per pixel, uncropped), low_dim float32 [D]."""
        if self.layout != "per_camera_images":
            raise ValueError(f"{self.root} stores {self.layout} observations, not per-camera images")
        c, r = divmod(int(obs_index), self.chunk_size)
        rgb, pcd, low = self._chunk(c)
        return {"rgb": np.array(rgb[r], np.uint8), "pcd": np.array(pcd[r], np.float32),
                "low_dim": np.array(low[r], np.float32)}

    def observation(self, obs_index: int) -> tuple[np.ndarray, np.ndarray]:
        """The sample's point cloud ``(xyz float32 [N,3], rgb uint8 [N,3])``, cropped to the scene bounds and
        subsampled, whatever the layout (the per-camera layout crops and subsamples here, at read time)."""
        c, r = divmod(int(obs_index), self.chunk_size)
        if self.layout == "compact":
            xyz, rgb, off = self._chunk(c)
            lo, hi = int(off[r]), int(off[r + 1])
            return decode_xyz(np.asarray(xyz[lo:hi]), self.encoding, self.bounds), np.array(rgb[lo:hi], np.uint8)
        if self._obs_index is None:
            self._obs_index = np.load(self.root / "obs" / "index.npy", allow_pickle=False)
        e, frame = (int(v) for v in self._obs_index[int(obs_index)])
        rgb, pcd, _ = self._chunk(c)
        return cloud_from_images(rgb[r], pcd[r], self.max_points, self.seed, self.tables["episodes"][e], frame,
                                 self.bounds)

    def __getitem__(self, i: int) -> dict:
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample {i} out of range for a replay of {n}")
        col = self.columns
        points, rgb = self.observation(col["obs_index"][i])
        e = int(col["episode"][i])
        return {
            "points": points, "rgb": rgb,
            "instruction": self.tables["instructions"][int(col["instruction"][i])],
            "action": col["action"][i].astype(np.float32),
            "kind": self.tables["kinds"][int(col["kind"][i])],
            "task": self.tables["tasks"][int(col["task"][i])],
            "episode": self.tables["episodes"][e], "episode_index": e,
            "frame": int(col["frame"][i]),
            "variation": int(col["variation"][i]),
            "target_pos": int(col["target_pos"][i]), "num_targets": int(col["num_targets"][i]),
            "gripper_pose": col["gripper_pose"][i].astype(np.float32),
            "gripper_open": float(col["gripper_open"][i]),
        }

    def pools(self) -> dict[str, np.ndarray]:
        """Sample indices per kind."""
        k = self.columns["kind"]
        return {name: np.flatnonzero(k == i).astype(np.int64) for i, name in enumerate(self.tables["kinds"])}

    def indices(self, task: str | None = None, kind: str | None = None) -> np.ndarray:
        m = np.ones(len(self), bool)
        if task is not None:
            m &= self.columns["task"] == self.tables["tasks"].index(task)
        if kind is not None:
            m &= self.columns["kind"] == self.tables["kinds"].index(kind)
        return np.flatnonzero(m).astype(np.int64)

    def sampler(self, batch_size: int, seed: int | None = None, num_batches: int | None = None,
                strategy: str | None = None, task_balance: str = "none"):
        """The training sampler: cyclic alternation between the keyframe and demo-aug pools for optimized
        replays (periods from the replay config; ``task_balance`` "pool" or "task": tasks drawn equally often,
        ``TaskBalancedSampler``), uniform over all samples for conventional ones."""
        cfg = self.manifest.get("config", {})
        seed = cfg.get("seed", 0) if seed is None else seed
        strategy = strategy or self.strategy
        if strategy == "conventional":
            return UniformSampler(len(self), batch_size, seed=seed, num_batches=num_batches)
        p = self.pools()
        if task_balance != "none":
            return TaskBalancedSampler({KEYFRAME: p[KEYFRAME], DEMO_AUG: p[DEMO_AUG]}, self.columns["task"],
                                       batch_size, {KEYFRAME: cfg.get("keyframe_period", 1),
                                                    DEMO_AUG: cfg.get("demo_aug_period", 1)},
                                       seed=seed, num_batches=num_batches, balance=task_balance)
        return CyclicAlternatingSampler.from_pools(p[KEYFRAME], p[DEMO_AUG], batch_size,
                                                   cfg.get("keyframe_period", 1), cfg.get("demo_aug_period", 1),
                                                   seed=seed, num_batches=num_batches)


# --------------------------------------------------------------------------------------------------- compare


def _entropy(hist) -> float:
    h = np.asarray(hist, np.float64)
    if h.sum() <= 0:
        return 0.0
    p = h[h > 0] / h.sum()
    return float(-(p * np.log2(p)).sum())


def replay_summary(manifest: dict) -> dict:
    """The short JSON summary a CLI prints after a build."""
    keys = ("path", "strategy", "bytes_on_disk", "num_samples", "num_observations", "num_unique_pairs",
            "counts_per_kind", "counts_per_task", "temporal_histogram", "build_seconds", "content_hash")
    out = {k: manifest.get(k) for k in keys if k in manifest}
    out["cleaning"] = {r: v["num_changed"] for r, v in manifest.get("cleaning", {}).get("remedies", {}).items()}
    if "storage" in manifest:
        out["observation_layout"] = manifest["storage"]["observation_layout"]
        out["observation_data_bytes_by_layout"] = manifest["storage"]["observation_data_bytes_by_layout"]
    return out


def compare_replays(a, b, png_path=None) -> dict:
    """Compare two replay folders: ``{"rows": [{metric, a, b, b_over_a}], "png": path | None, "table": str}``.

    The PNG shows the two temporal histograms (fraction of samples per target keyframe position) side by side.
    """
    ma, mb = (json.loads((Path(x) / "manifest.json").read_text()) for x in (a, b))

    def row(metric, va, vb):
        ratio = (vb / va) if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and va else None
        return {"metric": metric, "a": va, "b": vb, "b_over_a": None if ratio is None else round(ratio, 4)}

    sa, sb = ma.get("storage", {}), mb.get("storage", {})
    rows = [row("strategy", ma["strategy"], mb["strategy"]),
            row("observation_layout", sa.get("observation_layout", "compact"), sb.get("observation_layout",
                                                                                       "compact")),
            row("bytes_on_disk", ma["bytes_on_disk"], mb["bytes_on_disk"]),
            row("num_samples", ma["num_samples"], mb["num_samples"]),
            *[row(f"observation_data_bytes[{lay}]", sa["observation_data_bytes_by_layout"][lay],
                  sb["observation_data_bytes_by_layout"][lay])
              for lay in LAYOUTS if sa.get("observation_data_bytes_by_layout") and
              sb.get("observation_data_bytes_by_layout")],
            row("num_observations", ma["num_observations"], mb["num_observations"]),
            row("num_unique_pairs", ma["num_unique_pairs"], mb["num_unique_pairs"]),
            row("duplicate_samples", ma["num_samples"] - ma["num_unique_pairs"],
                mb["num_samples"] - mb["num_unique_pairs"])]
    for k in KINDS:
        rows.append(row(f"samples[{k}]", ma["counts_per_kind"].get(k, 0), mb["counts_per_kind"].get(k, 0)))
    for t in sorted(set(ma["counts_per_task"]) | set(mb["counts_per_task"])):
        rows.append(row(f"samples[{t}]", ma["counts_per_task"].get(t, 0), mb["counts_per_task"].get(t, 0)))
    for name, key in (("temporal_entropy_bits", "temporal_histogram"),
                      ("temporal_entropy_normalized_bits", "temporal_histogram_normalized")):
        rows.append(row(name, round(_entropy(ma[key]), 4), round(_entropy(mb[key]), 4)))

    def late_early(h):
        h = np.asarray(h, np.float64)
        half = len(h) // 2
        return round(float(h[half:].sum() / h[:half].sum()), 4) if half and h[:half].sum() > 0 else None

    rows.append(row("late_over_early_normalized", late_early(ma["temporal_histogram_normalized"]),
                    late_early(mb["temporal_histogram_normalized"])))
    out = {"a": str(a), "b": str(b), "rows": rows, "png": None}
    if png_path is not None:
        out["png"] = str(_plot_histograms(ma, mb, Path(png_path), str(a), str(b)))
    out["table"] = format_table(rows)
    return out


def format_table(rows: list[dict]) -> str:
    cells = [["metric", "a", "b", "b/a"]] + [[str(r["metric"]), str(r["a"]), str(r["b"]),
                                               "" if r["b_over_a"] is None else f"{r['b_over_a']:.3f}"] for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(4)]
    lines = ["  ".join(c[i].ljust(widths[i]) for i in range(4)) for c in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _plot_histograms(ma: dict, mb: dict, png: Path, label_a: str, label_b: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, key, xlabel in ((axes[0], "temporal_histogram", "target keyframe position"),
                            (axes[1], "temporal_histogram_normalized", "target position / keyframes (tenths)")):
        ha, hb = np.asarray(ma[key], float), np.asarray(mb[key], float)
        n = max(len(ha), len(hb))
        ha, hb = np.pad(ha, (0, n - len(ha))), np.pad(hb, (0, n - len(hb)))
        x = np.arange(n)
        ax.bar(x - 0.2, ha / max(ha.sum(), 1), width=0.4, label=f"{ma['strategy']} ({int(ha.sum())})")
        ax.bar(x + 0.2, hb / max(hb.sum(), 1), width=0.4, label=f"{mb['strategy']} ({int(hb.sum())})")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of samples")
        ax.legend(fontsize=8)
    fig.suptitle(f"temporal histograms: {Path(label_a).name} vs {Path(label_b).name}", fontsize=10)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(png, buf.getvalue())
    return png


__all__ = ["build_replay", "compare_replays", "replay_summary", "format_table", "ReplayBuffer", "ReplayBuildError",
           "observation_cloud", "camera_images", "cloud_from_images", "resolve_layout", "LAYOUTS", "encode_xyz",
           "decode_xyz"]
