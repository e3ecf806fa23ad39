"""Episode store: one compressed file per demonstration, written atomically, plus an index.

The Episode contract (ARCHITECTURE.md): per recorded frame, the four RGB-D cameras with intrinsics and
extrinsics, the gripper pose, gripper open state, joint positions and velocities, and the ignore-collisions
flag of the motion that leads to the next keyframe; plus the expert's keyframe indices and actions, task,
variation, instruction, seed, perturbation and success. RGB is uint8, depth float16 metres; ``semantic`` (uint8 label bits:
``MASK_NAMED`` on the object the instruction names by colour, ``MASK_ROBOT`` on the robot) where recorded.

Files are ``.npz`` archives (zip with CRC checks, no pickles: ``allow_pickle=False`` on load).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from tgm.core.io import atomic_write_bytes, atomic_write_json
from tgm.core.types import Episode

INDEX_NAME = "index.json"
ARRAY_FIELDS = (
    "rgb", "depth", "intrinsics", "extrinsics", "gripper_pose", "gripper_open", "joint_positions",
    "joint_velocities", "ignore_collisions", "keyframes", "keyframe_actions",
)


class CorruptEpisodeError(RuntimeError):
    """An episode file is truncated, unreadable or incomplete; the message names the file."""


def episode_filename(task: str, seed: int, perturbation: str | None = None, named: int = 0) -> str:
    suffix = f"_{perturbation}" if perturbation else ""
    return f"{task}{suffix}_seed{seed:07d}" + (f"_named{named}" if named else "") + ".npz"


def save_episode(ep: Episode, path: str | Path) -> int:
    """Write atomically (temp file + rename); return bytes on disk."""
    import io

    path = Path(path)
    arrays = {name: np.asarray(getattr(ep, name)) for name in ARRAY_FIELDS}
    arrays["rgb"] = arrays["rgb"].astype(np.uint8, copy=False)
    arrays["depth"] = arrays["depth"].astype(np.float16, copy=False)
    if ep.semantic is not None:
        arrays["semantic"] = np.asarray(ep.semantic).astype(np.uint8, copy=False)
    arrays["header"] = np.frombuffer(json.dumps(ep.header()).encode(), dtype=np.uint8)
    buf = io.BytesIO()
    # np.savez_compressed's format with a faster deflate level (3: ~40% less time than 6, ~10% more bytes)
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=3) as zf:
        for name, arr in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(arr), allow_pickle=False)
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return len(data)


def load_episode(path: str | Path, frames: bool = True) -> Episode:
    """Load an episode; ``frames=False`` skips the image arrays (fast metadata and trajectory access)."""
    path = Path(path)
    if not path.exists():
        raise CorruptEpisodeError(f"episode file missing: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["header"]).decode())
            data = {}
            for name in ARRAY_FIELDS:
                if not frames and name in ("rgb", "depth"):
                    continue
                data[name] = z[name]
            if frames and "semantic" in z.files:
                data["semantic"] = z["semantic"]
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError, json.JSONDecodeError) as e:
        raise CorruptEpisodeError(f"corrupt or truncated episode file {path}: {type(e).__name__}: {e}") from e
    if not frames:
        t = header["num_frames"]
        data["rgb"] = np.zeros((t, 0, 0, 0, 3), np.uint8)
        data["depth"] = np.zeros((t, 0, 0, 0), np.float16)
    keys = ("task", "variation", "instruction", "seed", "success", "camera_names", "perturbation",
            "instructions", "control_hz", "meta")
    return Episode(**{k: header[k] for k in keys}, **data)


def verify_episode(path: str | Path) -> str | None:
    """Return None when the file is whole, else a reason (CRC of every member checked)."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                return f"CRC mismatch in member {bad}"
            names = {n.removesuffix(".npy") for n in zf.namelist()}
        missing = set(ARRAY_FIELDS) - names
        if missing:
            return f"missing arrays {sorted(missing)}"
        load_episode(path, frames=False)
    except Exception as e:  # noqa: BLE001 - any failure means the file is not usable
        return f"{type(e).__name__}: {e}"
    return None


class EpisodeStore:
    """A folder of episode files with an ``index.json`` (entries keyed by file name)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @property
    def index_path(self) -> Path:
        return self.root / INDEX_NAME

    def read_index(self) -> dict:
        if not self.index_path.exists():
            return {"episodes": {}}
        try:
            return json.loads(self.index_path.read_text())
        except json.JSONDecodeError as e:
            raise CorruptEpisodeError(f"corrupt index {self.index_path}: {e}") from e

    def write_index(self, index: dict) -> None:
        atomic_write_json(self.index_path, index)

    def add(self, ep: Episode, extra: dict | None = None) -> dict:
        """Save one episode and return its index entry (the caller merges entries into the index)."""
        self.root.mkdir(parents=True, exist_ok=True)
        named = int(ep.meta.get("named", 0))
        name = episode_filename(ep.task, ep.seed, ep.perturbation, named)
        nbytes = save_episode(ep, self.root / name)
        entry = {**ep.header(), "file": name, "bytes": nbytes, **(extra or {})}
        return entry

    def entries(self, task: str | None = None, successful_only: bool = True) -> list[dict]:
        eps = self.read_index().get("episodes", {})
        out = [e for e in eps.values() if (task is None or e["task"] == task)
               and (not successful_only or e.get("success"))]
        return sorted(out, key=lambda e: (e["task"], e.get("perturbation") or "", e["seed"]))

    def load(self, entry_or_name, frames: bool = True) -> Episode:
        name = entry_or_name["file"] if isinstance(entry_or_name, dict) else entry_or_name
        return load_episode(self.root / name, frames=frames)

    def verify(self) -> dict[str, str]:
        """Map file name -> problem, for every indexed or present episode file that is not whole."""
        problems = {}
        present = {p.name for p in self.root.glob("*.npz")}
        if not self.index_path.exists():   # the index is what the replay builds from: a store without one is broken
            problems[INDEX_NAME] = "missing (rerun `tgm demos generate` on this folder to rebuild it)"
        try:
            indexed = set(self.read_index().get("episodes", {}))
        except CorruptEpisodeError as e:
            problems[INDEX_NAME] = str(e)
            indexed = set()
        for name in sorted(indexed | present):
            if name not in present:
                problems[name] = "indexed but missing"
                continue
            reason = verify_episode(self.root / name)
            if reason:
                problems[name] = reason
        return problems

    def content_hash(self) -> str:
        """Hash of the index entries (file names, sizes and episode headers) - stable across processes."""
        import hashlib

        idx = self.read_index().get("episodes", {})
        return hashlib.sha256(json.dumps(idx, sort_keys=True).encode()).hexdigest()[:16]


__all__ = ["Episode", "EpisodeStore", "CorruptEpisodeError", "save_episode", "load_episode", "verify_episode",
           "episode_filename"]
