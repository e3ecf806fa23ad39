"""Replay folder format: the on-disk layout, the xyz encodings and the chunk writers.

Layout of a replay folder (every file written atomically; the folder itself is built under a temporary name
and renamed into place, so a half-built replay never shows up under ``out_dir``). Observations are stored in
one of two layouts (``ReplayConfig.observation_layout``; ``auto`` = per_camera_images for the conventional
strategy, compact for the optimized one), all chunks uncompressed, memory-mappable ``.npy``:

``compact`` (the fused cloud, cropped to the scene bounds and subsampled once, at build time)::

    obs/obs_00000.xyz.npy   int16 [M, 3] (quantised over SCENE_BOUNDS) or float16
    obs/obs_00000.rgb.npy   uint8 [M, 3]
    obs/obs_00000.off.npy   int64 [n + 1] point offsets of the chunk's n observations
    obs/obs_00000.sem.npy   uint8 [M] 1 = a point of the object the instruction names by colour (only where
                            a chunk's episodes recorded the mask; a missing file reads as zeros)

``per_camera_images`` (what YARR's UniformReplayBuffer keeps for PerAct / RVT-2: per observation and camera the
RGB image and the uncropped world-xyz point-cloud image, plus the low-dim state; no compression)::

    obs/img_00000.rgb.npy   uint8   [n, C, 3, H, W]
    obs/img_00000.pcd.npy   float32 [n, C, 3, H, W] world xyz of every pixel (NaN where the depth is invalid)
    obs/img_00000.low.npy   float32 [n, D] gripper open, gripper pose (7), joint positions
    obs/img_00000.sem.npy   uint8   [n, C, H, W] the semantic mask per pixel (as for compact: where recorded)
    obs/index.npy           int32   [num_observations, 2] (episode index, frame) of each observation

and for both::

    samples.npz             per-sample columns (obs index, action, kind, task, episode, frame, ...; see
                            STORED_COLUMN_NAMES for the one column stored under another name)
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
import zipfile
from pathlib import Path

import numpy as np

from tgm.config import ReplayConfig
from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.io import atomic_write_bytes
from tgm.data.episodes import CorruptEpisodeError

FORMAT_VERSION = 2  # 2: observation layouts (per_camera_images | compact)
LAYOUTS = ("per_camera_images", "compact")
# In-memory column name -> its samples.npz member name, where they differ. The target keyframe index
# (``SampleRef.target_keyframe``) is stored as "target_pos": renaming the member would change the file's bytes.
STORED_COLUMN_NAMES = {"target_keyframe": "target_pos"}


def stored_columns(columns: dict) -> dict:
    """The sample columns under their samples.npz member names (order kept)."""
    return {STORED_COLUMN_NAMES.get(k, k): v for k, v in columns.items()}


def loaded_columns(members: dict) -> dict:
    """samples.npz members under their in-memory column names (order kept)."""
    names = {v: k for k, v in STORED_COLUMN_NAMES.items()}
    return {names.get(k, k): v for k, v in members.items()}


def resolve_layout(cfg: ReplayConfig) -> str:
    """The observation layout a config asks for (``auto``: per_camera_images for conventional, else compact)."""
    layout = getattr(cfg, "observation_layout", "auto")
    if layout == "auto":
        return "per_camera_images" if cfg.strategy == "conventional" else "compact"
    return layout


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



def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def npz_bytes(arrays: dict) -> bytes:
    """An uncompressed .npz with fixed member timestamps (np.savez stamps the wall clock: bytes would differ)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, npy_bytes(arrays[name]))
    return buf.getvalue()


class CompactChunkWriter:
    """Fused clouds (compact layout): xyz encoded int16/float16 [M,3], rgb uint8 [M,3], point offsets."""

    def __init__(self, folder: Path, chunk_size: int, encoding: str):
        self.folder, self.chunk_size, self.encoding = folder, int(chunk_size), encoding
        self.folder.mkdir(parents=True, exist_ok=True)
        self.count, self._xyz, self._rgb, self._sem = 0, [], [], []
        self.chunks = 0

    def add(self, xyz: np.ndarray, rgb: np.ndarray, semantic: np.ndarray | None = None) -> int:
        self._xyz.append(encode_xyz(xyz, self.encoding))
        self._rgb.append(rgb.astype(np.uint8))
        self._sem.append(semantic)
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
        atomic_write_bytes(f"{stem}.xyz.npy", npy_bytes(xyz))
        atomic_write_bytes(f"{stem}.rgb.npy", npy_bytes(rgb))
        atomic_write_bytes(f"{stem}.off.npy", npy_bytes(off))
        if any(m is not None and m.any() for m in self._sem):
            sem = [np.zeros(n, np.uint8) if m is None else np.asarray(m, np.uint8) for m, n in zip(self._sem, sizes)]
            atomic_write_bytes(f"{stem}.sem.npy", npy_bytes(np.concatenate(sem)))
        self.chunks += 1
        self._xyz, self._rgb, self._sem = [], [], []


class ImageChunkWriter:
    """Per-camera images (YARR-style): rgb uint8 [C,3,H,W], point-cloud image float32 [C,3,H,W], low-dim."""

    def __init__(self, folder: Path, chunk_size: int):
        self.folder, self.chunk_size = folder, int(chunk_size)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.count, self.chunks = 0, 0
        self._rgb, self._pcd, self._low, self._sem, self.index = [], [], [], [], []
        self.shape: tuple | None = None

    def add(self, rgb: np.ndarray, pcd: np.ndarray, low: np.ndarray, episode: int, frame: int,
            episode_name: str = "", semantic: np.ndarray | None = None) -> int:
        if self.shape is None:
            self.shape = (tuple(rgb.shape), int(low.shape[0]))
        elif (tuple(rgb.shape), int(low.shape[0])) != self.shape:
            raise CorruptEpisodeError(f"episode {episode_name}: camera images {rgb.shape} / low-dim "
                                      f"{low.shape} differ from the replay's {self.shape}")
        self._rgb.append(rgb)
        self._pcd.append(pcd)
        self._low.append(low)
        self._sem.append(semantic)
        self.index.append((episode, frame))
        self.count += 1
        if len(self._rgb) >= self.chunk_size:
            self.flush()
        return self.count - 1

    def flush(self) -> None:
        if not self._rgb:
            return
        stem = self.folder / f"img_{self.chunks:05d}"
        atomic_write_bytes(f"{stem}.rgb.npy", npy_bytes(np.stack(self._rgb).astype(np.uint8)))
        atomic_write_bytes(f"{stem}.pcd.npy", npy_bytes(np.stack(self._pcd).astype(np.float32)))
        atomic_write_bytes(f"{stem}.low.npy", npy_bytes(np.stack(self._low).astype(np.float32)))
        if any(m is not None and m.any() for m in self._sem):
            shape = self._rgb[0].shape[:1] + self._rgb[0].shape[2:]
            sem = [np.zeros(shape, np.uint8) if m is None else np.asarray(m, np.uint8) for m in self._sem]
            atomic_write_bytes(f"{stem}.sem.npy", npy_bytes(np.stack(sem)))
        self.chunks += 1
        self._rgb, self._pcd, self._low, self._sem = [], [], [], []

    def close(self) -> None:
        self.flush()
        atomic_write_bytes(self.folder / "index.npy",
                           npy_bytes(np.asarray(self.index, np.int32).reshape(-1, 2)))
