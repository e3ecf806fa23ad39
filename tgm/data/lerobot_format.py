"""LeRobot's dataset format v3.0 (lerobot 0.4.x) written with pyarrow, pandas and OpenCV: no lerobot, no torch.

The files are those that lerobot 0.4.4's ``LeRobotDataset.create(..., use_videos=False)``, ``add_frame``,
``save_episode`` and ``finalize`` write (its ``datasets/utils.py``, ``lerobot_dataset.py``, ``compute_stats.py``):

- ``meta/info.json``: ``codebase_version`` "v3.0", fps, totals, path templates, the features with lerobot's
  own ``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index`` last;
- ``meta/tasks.parquet``: the task strings (the pandas index) and their ``task_index``;
- ``meta/episodes/chunk-000/file-000.parquet``: per episode its tasks, length, data file, frame range and stats;
- ``meta/stats.json``: per feature min, max, mean, std, count, q01 ... q99, aggregated over the episodes;
- ``data/chunk-CCC/file-FFF.parquet``: a row per frame, a row group per episode, a new file past 100 MB; images
  are PNG bytes in HF datasets' ``Image`` struct and the schema carries the HF ``datasets`` features.

The stats are exact (numpy) where lerobot's are histogram estimates; their keys, shapes and types are lerobot's.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE, DATA_FILE_MB, VIDEO_FILE_MB = 1000, 100, 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": (1,), "names": None},
    "frame_index": {"dtype": "int64", "shape": (1,), "names": None},
    "episode_index": {"dtype": "int64", "shape": (1,), "names": None},
    "index": {"dtype": "int64", "shape": (1,), "names": None},
    "task_index": {"dtype": "int64", "shape": (1,), "names": None},
}
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
_IMAGE_TYPE = pa.struct({"bytes": pa.binary(), "path": pa.string()})


def _arrow_field(key: str, ft: dict) -> tuple[pa.Field, dict]:
    """The Arrow field of a lerobot feature and its HF ``datasets`` feature (``get_hf_features_from_features``)."""
    dtype, shape = ft["dtype"], tuple(ft["shape"])
    if dtype == "image":
        return pa.field(key, _IMAGE_TYPE), {"_type": "Image"}
    value = pa.from_numpy_dtype(np.dtype(dtype))
    if shape == (1,):
        return pa.field(key, value), {"dtype": dtype, "_type": "Value"}
    if len(shape) == 1:
        return (pa.field(key, pa.list_(value, shape[0])),
                {"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "List"})
    if len(shape) == 2:   # HF Array2D: nested lists, its extension type named in the field's metadata
        meta = {"ARROW:extension:name": "datasets.features.features.Array2DExtensionType",
                "ARROW:extension:metadata": json.dumps([list(shape), dtype])}
        return (pa.field(key, pa.list_(pa.list_(value)), metadata=meta),
                {"shape": list(shape), "dtype": dtype, "_type": "Array2D"})
    raise ValueError(f"{key}: shape {shape} is not exported")


def data_schema(features: dict) -> pa.Schema:
    fields, hf = zip(*(_arrow_field(k, ft) for k, ft in features.items()))
    meta = {"huggingface": json.dumps({"info": {"features": dict(zip(features, hf))}})}
    return pa.schema(list(fields), metadata=meta)


def _column(values, field: pa.Field) -> pa.Array:
    if field.type == _IMAGE_TYPE:
        return pa.array(values, _IMAGE_TYPE)
    arr = np.ascontiguousarray(values)
    if pa.types.is_fixed_size_list(field.type):
        return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])
    if pa.types.is_list(field.type):   # [T, H, W] -> list<list<value>>
        T, H, W = arr.shape
        inner = pa.ListArray.from_arrays(pa.array(np.arange(T * H + 1, dtype=np.int32) * W), pa.array(arr.reshape(-1)))
        return pa.ListArray.from_arrays(pa.array(np.arange(T + 1, dtype=np.int32) * H), inner)
    return pa.array(arr.reshape(len(arr)), field.type)


def png_frames(images: np.ndarray) -> list[dict]:
    """[T, H, W, 3] uint8 RGB -> HF ``Image`` structs, lossless (PNG level 6, lerobot's), named as lerobot's."""
    out = []
    for t, img in enumerate(images):
        ok, buf = cv2.imencode(".png", cv2.cvtColor(np.asarray(img, np.uint8), cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_PNG_COMPRESSION, 6])
        if not ok:
            raise RuntimeError("PNG encoding failed")
        out.append({"bytes": buf.tobytes(), "path": f"frame-{t:06d}.png"})
    return out


def feature_stats(values: np.ndarray, image: bool) -> dict[str, np.ndarray]:
    """lerobot's episode stats: images per channel in [0, 1], shaped (3, 1, 1); other features over every axis
    but the last ([T] -> (1,), [T, 8] -> (8,), [T, H, W] -> (W,)); min and max keep the feature's dtype."""
    if image:
        flat = np.asarray(values).reshape(-1, 3).astype(np.float64) / 255.0
    else:
        values = np.asarray(values)
        flat = values.reshape(-1, values.shape[-1] if values.ndim > 1 else 1)
    as_float = flat.astype(np.float64)
    stats = {"min": flat.min(0), "max": flat.max(0), "mean": as_float.mean(0), "std": as_float.std(0),
             "count": np.array([len(values)])}
    stats.update({k: np.quantile(as_float, q, axis=0) for k, q in QUANTILES.items()})
    if image:
        stats = {k: v if k == "count" else v.reshape(3, 1, 1) for k, v in stats.items()}
    return stats


def aggregate_stats(episodes: list[dict]) -> dict:
    """lerobot's ``aggregate_feature_stats``: count-weighted means, quantiles and pooled variance."""
    out = {}
    for key in episodes[0]:
        st = [e[key] for e in episodes]
        n = np.array([s["count"][0] for s in st], np.float64)
        w = n.reshape(-1, *([1] * np.ndim(st[0]["mean"])))
        means = np.stack([s["mean"] for s in st])
        mean = (means * w).sum(0) / n.sum()
        var = ((np.stack([s["std"] for s in st]) ** 2 + (means - mean) ** 2) * w).sum(0) / n.sum()
        out[key] = {"min": np.min([s["min"] for s in st], 0), "max": np.max([s["max"] for s in st], 0),
                    "mean": mean, "std": np.sqrt(var), "count": np.array([int(n.sum())])}
        out[key].update({q: (np.stack([s[q] for s in st]) * w).sum(0) / n.sum() for q in QUANTILES})
    return out


class LeRobotWriter:
    """Writes a LeRobot v3.0 dataset folder episode by episode; ``close`` writes the metadata."""

    def __init__(self, root, fps: int, features: dict, robot_type: str | None = None):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=False)
        self.fps = int(fps)
        self.features = {**features, **DEFAULT_FEATURES}
        self.schema = data_schema(self.features)
        self.robot_type = robot_type
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict] = []
        self.stats: list[dict] = []
        self.frames, self.chunk, self.file, self.writer = 0, 0, 0, None

    def add_episode(self, frames: dict, task: str) -> None:
        """``frames``: every feature of ``features`` for each of the episode's T frames (images [T, H, W, 3]
        uint8, the rest [T, *shape]); lerobot's own columns are filled here."""
        T = len(next(iter(frames.values())))
        idx = len(self.episodes)
        ti = self.tasks.setdefault(task, len(self.tasks))
        cols = {**frames, "timestamp": (np.arange(T) / self.fps).astype(np.float32),
                "frame_index": np.arange(T), "episode_index": np.full(T, idx),
                "index": np.arange(self.frames, self.frames + T), "task_index": np.full(T, ti)}
        cols = {k: np.asarray(cols[k], ft["dtype"]) if ft["dtype"] != "image" else np.asarray(cols[k], np.uint8)
                for k, ft in self.features.items()}
        stats = {k: feature_stats(v, self.features[k]["dtype"] == "image") for k, v in cols.items()}
        table = pa.Table.from_arrays(
            [_column(png_frames(v) if self.features[k]["dtype"] == "image" else v, self.schema.field(k))
             for k, v in cols.items()], schema=self.schema)
        self._write(table)
        self.episodes.append({"episode_index": idx, "tasks": [task], "length": T, "data/chunk_index": self.chunk,
                              "data/file_index": self.file, "dataset_from_index": self.frames,
                              "dataset_to_index": self.frames + T,
                              **{f"stats/{k}/{s}": v.tolist() for k, st in stats.items() for s, v in st.items()},
                              "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.stats.append(stats)
        self.frames += T

    def _path(self) -> Path:
        return self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)

    def _write(self, table: pa.Table) -> None:
        if self.writer is not None and self._path().stat().st_size >= DATA_FILE_MB * 2**20:
            self.writer.close()   # lerobot's roll-over: the next file, the next chunk after 1000 files
            self.writer, self.file = None, (self.file + 1) % CHUNKS_SIZE
            self.chunk += self.file == 0
        if self.writer is None:
            self._path().parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self._path(), self.schema, compression="snappy", use_dictionary=True)
        self.writer.write_table(table)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None
        meta = self.root / "meta"
        (meta / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
        rows = {k: [e[k] for e in self.episodes] for k in self.episodes[0]}
        pq.write_table(pa.Table.from_pydict(rows), self.root / EPISODES_PATH, compression="snappy")
        pd.DataFrame({"task_index": list(self.tasks.values())}, index=list(self.tasks)).to_parquet(
            meta / "tasks.parquet")
        stats = {k: {s: v.tolist() for s, v in st.items()} for k, st in aggregate_stats(self.stats).items()}
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": self.robot_type,
                "total_episodes": len(self.episodes), "total_frames": self.frames, "total_tasks": len(self.tasks),
                "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB,
                "video_files_size_in_mb": VIDEO_FILE_MB, "fps": self.fps,
                "splits": {"train": f"0:{len(self.episodes)}"}, "data_path": DATA_PATH, "video_path": None,
                "features": {k: {**ft, "shape": list(ft["shape"])} for k, ft in self.features.items()}}
        for name, obj in (("info.json", info), ("stats.json", stats)):
            (meta / name).write_text(json.dumps(obj, indent=4, ensure_ascii=False))
