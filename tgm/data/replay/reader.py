"""Reading a replay folder back: samples by index, pools by kind, and the training sampler that fits the replay."""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path

import numpy as np

from tgm.core.io import sha256_file
from tgm.data.replay.format import LAYOUTS, decode_xyz, loaded_columns
from tgm.data.replay.observations import cloud_from_images
from tgm.data.sampling import (
    DEMO_AUG,
    KEYFRAME,
    CyclicAlternatingSampler,
    TaskBalancedSampler,
    TaskUniformSampler,
    UniformSampler,
)


class CorruptReplayError(ValueError):
    """A replay file is missing, truncated or altered (its checksum differs from the manifest's); names the file."""


class ReplayBuffer:
    """Read a replay folder: ``len``, ``buf[i]`` -> sample dict, pools by kind and the matching sampler.

    Every file is checked against the size and SHA-256 the manifest recorded at build time before it is used
    (``samples.npz`` and ``tables.json`` on opening, each chunk the first time it is read), so flipped bits or a
    truncated chunk are a ``CorruptReplayError`` naming the file, never silently trained on."""

    def __init__(self, root, max_open_chunks: int = 64):
        self.root = Path(root)
        mpath = self.root / "manifest.json"
        if not mpath.exists():
            raise FileNotFoundError(f"{self.root} is not a replay folder (no manifest.json)")
        try:
            self.manifest = json.loads(mpath.read_text())
        except (ValueError, UnicodeDecodeError) as e:
            raise CorruptReplayError(f"{mpath}: not valid JSON ({e})") from None
        self._checksums = {f["path"]: (int(f["bytes"]), f["sha256"]) for f in self.manifest.get("files", [])}
        self._verified: set[str] = set()
        try:
            self.tables = json.loads(self._verify("tables.json").read_text())
            with np.load(self._verify("samples.npz"), allow_pickle=False) as z:
                self.columns = loaded_columns({k: z[k] for k in z.files})
        except CorruptReplayError:
            raise
        except Exception as e:  # noqa: BLE001 - any unreadable file is named (files without a recorded checksum)
            raise CorruptReplayError(f"{self.root}: cannot read the replay ({type(e).__name__}: {e})") from None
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

    def _verify(self, rel: str) -> Path:
        """``root/rel`` after checking its size and SHA-256 against the manifest (once per process)."""
        path = self.root / rel
        if rel in self._verified:
            return path
        if not path.is_file():
            raise CorruptReplayError(f"{path}: missing from the replay")
        want = self._checksums.get(rel)
        if want is not None:
            size = path.stat().st_size
            if size != want[0]:
                raise CorruptReplayError(f"{path}: {size} bytes where the replay's manifest recorded {want[0]} "
                                         f"(truncated or replaced); rebuild the replay")
            if not sha256_file(path).startswith(want[1]):
                raise CorruptReplayError(f"{path}: checksum differs from the replay's manifest (the file was "
                                         f"altered or corrupted); rebuild the replay")
        self._verified.add(rel)
        return path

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
        arrs = tuple(np.load(self._verify(f"obs/{stem.name}.{part}.npy"), mmap_mode="r", allow_pickle=False)
                     for part in parts)
        sem = f"obs/{stem.name}.sem.npy"   # the semantic mask, where the chunk's episodes recorded one
        arrs += (np.load(self._verify(sem), mmap_mode="r", allow_pickle=False) if (self.root / sem).exists()
                 else None,)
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
        rgb, pcd, low, _ = self._chunk(c)
        return {"rgb": np.array(rgb[r], np.uint8), "pcd": np.array(pcd[r], np.float32),
                "low_dim": np.array(low[r], np.float32)}

    def observation(self, obs_index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sample's point cloud ``(xyz float32 [N,3], rgb uint8 [N,3], semantic uint8 [N])``, cropped to the
        scene bounds and subsampled, whatever the layout (the per-camera layout crops and subsamples here, at read
        time); ``semantic`` holds the label bits (``MASK_NAMED`` on the object the instruction names by colour,
        ``MASK_ROBOT`` on the robot), zeros where the replay has no mask."""
        c, r = divmod(int(obs_index), self.chunk_size)
        if self.layout == "compact":
            xyz, rgb, off, sem = self._chunk(c)
            lo, hi = int(off[r]), int(off[r + 1])
            mask = np.zeros(hi - lo, np.uint8) if sem is None else np.array(sem[lo:hi], np.uint8)
            return (decode_xyz(np.asarray(xyz[lo:hi]), self.encoding, self.bounds), np.array(rgb[lo:hi], np.uint8),
                    mask)
        if self._obs_index is None:
            self._obs_index = np.load(self._verify("obs/index.npy"), allow_pickle=False)
        e, frame = (int(v) for v in self._obs_index[int(obs_index)])
        rgb, pcd, _, sem = self._chunk(c)
        return cloud_from_images(rgb[r], pcd[r], self.max_points, self.seed, self.tables["episodes"][e], frame,
                                 self.bounds, None if sem is None else sem[r])

    def __getitem__(self, i: int) -> dict:
        """Sample ``i``: its cloud (with the semantic mask and the episode's other objects' colours), instruction,
        action, kind, task, episode, frame, ``target_keyframe`` (the index of the keyframe whose action labels it),
        ``num_targets`` (keyframes in its episode) and gripper state."""
        n = len(self)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample {i} out of range for a replay of {n}")
        col = self.columns
        points, rgb, semantic = self.observation(col["obs_index"][i])
        e = int(col["episode"][i])
        scene_colors = self.tables.get("scene_colors")
        return {
            "points": points, "rgb": rgb, "semantic": semantic,
            "scene_colors": list(scene_colors[e]) if scene_colors else [],
            "instruction": self.tables["instructions"][int(col["instruction"][i])],
            "action": col["action"][i].astype(np.float32),
            "kind": self.tables["kinds"][int(col["kind"][i])],
            "task": self.tables["tasks"][int(col["task"][i])],
            "episode": self.tables["episodes"][e], "episode_index": e,
            "frame": int(col["frame"][i]),
            "variation": int(col["variation"][i]),
            "target_keyframe": int(col["target_keyframe"][i]), "num_targets": int(col["num_targets"][i]),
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
                strategy: str | None = None, task_balance: str = "none", keyframe_period: int = 1,
                demo_aug_period: int = 1):
        """The training sampler: cyclic alternation between the keyframe and demo-aug pools for optimized
        replays (``keyframe_period`` then ``demo_aug_period`` batches per cycle, ``train`` config), uniform over all
        samples for conventional ones. ``task_balance`` "pool" or "task" (the ``train`` config) draws tasks equally
        often for either strategy: ``TaskBalancedSampler`` over the pools, ``TaskUniformSampler`` (RVT-2's
        task-uniform draws) over the conventional replay's samples; "none" keeps the uniform draws."""
        if task_balance not in ("none", "pool", "task"):
            raise ValueError(f"task_balance must be 'none', 'pool' or 'task', got {task_balance!r}")
        cfg = self.manifest.get("config", {})
        seed = cfg.get("seed", 0) if seed is None else seed
        strategy = strategy or self.strategy
        if strategy == "conventional":
            if task_balance != "none":
                return TaskUniformSampler(len(self), self.columns["task"], batch_size, seed=seed,
                                          num_batches=num_batches, balance=task_balance)
            return UniformSampler(len(self), batch_size, seed=seed, num_batches=num_batches)
        p = self.pools()
        if task_balance != "none":
            return TaskBalancedSampler({KEYFRAME: p[KEYFRAME], DEMO_AUG: p[DEMO_AUG]}, self.columns["task"],
                                       batch_size, {KEYFRAME: keyframe_period, DEMO_AUG: demo_aug_period},
                                       seed=seed, num_batches=num_batches, balance=task_balance)
        return CyclicAlternatingSampler.from_pools(p[KEYFRAME], p[DEMO_AUG], batch_size,
                                                   keyframe_period, demo_aug_period,
                                                   seed=seed, num_batches=num_batches)
