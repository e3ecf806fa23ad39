"""The replay writer: one episode's samples at a time into observation chunks and sample columns, then the
folder's ``samples.npz`` and ``tables.json``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.io import atomic_write_bytes, atomic_write_json
from tgm.core.pointcloud import crop_mask
from tgm.data.replay.format import (
    FORMAT_VERSION,
    CompactChunkWriter,
    ImageChunkWriter,
    npz_bytes,
    stored_columns,
)
from tgm.data.replay.observations import camera_images, observation_cloud
from tgm.data.sampling import KINDS

XYZ_ITEM = 2   # bytes of one stored xyz coordinate (int16 or float16)
# the sample columns and their stored dtype and shape (-1: one per sample)
COLUMNS = {"obs_index": (np.int64, None), "action": (np.float32, 8), "kind": (np.uint8, None),
           "task": (np.int16, None), "episode": (np.int32, None), "frame": (np.int32, None),
           "target_keyframe": (np.int16, None), "num_targets": (np.int16, None), "gripper_pose": (np.float32, 7),
           "gripper_open": (np.float32, None), "instruction": (np.int32, None), "variation": (np.int32, None)}


class ReplayWriter:
    """Writes a replay folder ``root``: ``add_episode`` per episode (its observations and samples), then
    ``finish`` (the columns and tables). ``layout``: per_camera_images or compact (``resolve_layout``). Counts the
    data bytes the written observations take in both layouts (the unwritten one computed, not written)."""

    def __init__(self, root: Path, cfg, layout: str, strategy_conventional: bool):
        self.root, self.replay, self.layout = Path(root), cfg, layout
        self.images = layout == "per_camera_images"
        self.conventional = strategy_conventional
        self.obs = (ImageChunkWriter(self.root / "obs", cfg.chunk_size) if self.images
                    else CompactChunkWriter(self.root / "obs", cfg.chunk_size, cfg.xyz_encoding))
        self.cols: dict[str, list] = {k: [] for k in COLUMNS}
        self.tasks: list[str] = []
        self.instructions: list[str] = []
        self.episodes: list[str] = []
        self.scene_colors: list[list[str]] = []
        self.layout_bytes = {"per_camera_images": 0, "compact": 0}
        self.cloud_seconds = 0.0

    def _observation(self, ep, frame: int, e_idx: int, name: str):
        """(payload for the chunk writer, (data bytes per_camera_images, data bytes compact)) of one frame."""
        cfg = self.replay
        if self.images:
            rgb_i, pcd_i, low_i = camera_images(ep, frame)
            sem_i = None if ep.semantic is None else np.asarray(ep.semantic[frame], np.uint8)
            n_pts = min(int(crop_mask(pcd_i.transpose(0, 2, 3, 1).reshape(-1, 3)).sum()),
                        cfg.max_points if cfg.max_points > 0 else 1 << 62)
            return ((rgb_i, pcd_i, low_i, e_idx, frame, name, sem_i),
                    (rgb_i.nbytes + pcd_i.nbytes + low_i.nbytes + 8, n_pts * (3 * XYZ_ITEM + 3) + 8))
        cloud = observation_cloud(ep, frame, cfg.max_points, cfg.seed, name)
        c_, h_, w_ = ep.depth.shape[1:]
        low_n = 1 + 7 + int(np.asarray(ep.joint_positions).reshape(ep.num_frames, -1).shape[1])
        return cloud, (c_ * h_ * w_ * (3 + 12) + 4 * low_n + 8, cloud[0].shape[0] * (3 * XYZ_ITEM + 3) + 8)

    def add_episode(self, ep, name: str, plan, samples) -> None:
        """``samples`` of episode ``ep`` (file ``name``) with the targets of its keyframe ``plan``: each frame's
        observation is written once (the conventional strategy: once per sample, as its buffer stores them)."""
        import time

        e_idx = len(self.episodes)
        self.episodes.append(name)
        self.scene_colors.append(list((ep.meta or {}).get("scene_colors") or []))
        if ep.task not in self.tasks:
            self.tasks.append(ep.task)
        if ep.instruction not in self.instructions:
            self.instructions.append(ep.instruction)
        clouds: dict[int, tuple] = {}
        obs_of_frame: dict[int, int] = {}
        cols = self.cols
        for s in samples:
            if s.frame not in clouds:
                t0 = time.perf_counter()
                clouds[s.frame] = self._observation(ep, s.frame, e_idx, name)
                self.cloud_seconds += time.perf_counter() - t0
            payload, (b_img, b_cmp) = clouds[s.frame]
            if self.conventional or s.frame not in obs_of_frame:
                oi = self.obs.add(*payload)
                obs_of_frame[s.frame] = oi
                self.layout_bytes["per_camera_images"] += b_img
                self.layout_bytes["compact"] += b_cmp
            else:
                oi = obs_of_frame[s.frame]
            cols["obs_index"].append(oi)
            cols["action"].append(plan.actions[s.target_keyframe])
            cols["kind"].append(KINDS.index(s.kind))
            cols["task"].append(self.tasks.index(ep.task))
            cols["episode"].append(e_idx)
            cols["frame"].append(s.frame)
            cols["target_keyframe"].append(s.target_keyframe)
            cols["num_targets"].append(len(plan))
            cols["gripper_pose"].append(ep.gripper_pose[s.frame])
            cols["gripper_open"].append(ep.gripper_open[s.frame])
            cols["instruction"].append(self.instructions.index(ep.instruction))
            cols["variation"].append(int(ep.variation))

    def finish(self) -> tuple[dict[str, np.ndarray], dict]:
        """Close the chunks, write ``samples.npz`` and ``tables.json``; (the sample arrays, the tables)."""
        cfg = self.replay
        if self.images:
            self.obs.close()
            image_shape = list(self.obs.shape[0]) if self.obs.shape else None
            low_dim = self.obs.shape[1] if self.obs.shape else None
        else:
            self.obs.flush()
            image_shape = low_dim = None
        arrays = {k: (np.asarray(self.cols[k], dt) if width is None else np.asarray(self.cols[k], dt).reshape(-1, width))
                  for k, (dt, width) in COLUMNS.items()}
        atomic_write_bytes(self.root / "samples.npz", npz_bytes(stored_columns(arrays)))
        tables = {"format_version": FORMAT_VERSION, "strategy": cfg.strategy, "kinds": list(KINDS),
                  "tasks": self.tasks, "episodes": self.episodes, "instructions": self.instructions,
                  "xyz_encoding": cfg.xyz_encoding, "bounds": list(SCENE_BOUNDS), "chunk_size": cfg.chunk_size,
                  "num_observations": self.obs.count, "num_chunks": self.obs.chunks,
                  "observation_layout": self.layout, "image_shape": image_shape, "low_dim": low_dim,
                  "max_points": cfg.max_points, "seed": cfg.seed, "scene_colors": self.scene_colors}
        atomic_write_json(self.root / "tables.json", tables)
        return arrays, tables

    def storage(self, arrays: dict, tables: dict) -> dict:
        """The manifest's ``storage`` entry: how the observations are kept and what they take."""
        image_shape = tables["image_shape"]
        return {
            "observation_layout": self.layout,
            "compressed": False,
            "note": ("uncompressed memory-mappable .npy chunks; per_camera_images = for every stored observation "
                     "and camera the RGB image uint8 [3,H,W] and the uncropped world-xyz point-cloud image "
                     "float32 [3,H,W] plus low-dim state, as YARR's UniformReplayBuffer keeps them for PerAct / "
                     "RVT-2 (no compression there either); compact = the fused cloud cropped to the scene bounds "
                     "and subsampled to max_points, xyz int16/float16 + rgb uint8"),
            "image_shape_per_camera_chw": None if image_shape is None else [image_shape[1], image_shape[2],
                                                                            image_shape[3]],
            "cameras": None if image_shape is None else image_shape[0],
            "observations_written": int(self.obs.count),
            "unique_observation_frames": int(np.unique(arrays["episode"].astype(np.int64) * (1 << 32)
                                                       + arrays["frame"]).size),
            # data bytes (no file headers) this replay's written observations take in each layout: the
            # written one equals bytes_observations up to headers; the other one is computed, not written
            "observation_data_bytes_by_layout": {k: int(v) for k, v in self.layout_bytes.items()},
        }
