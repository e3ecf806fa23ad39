"""Demo export: robomimic's HDF5 layout read back with h5py; the LeRobot folder read back file by file with pyarrow
and PIL against LeRobot 0.4.4's format v3.0 (every run), and with lerobot's own ``LeRobotDataset`` where lerobot
imports (it needs a torchvision built for the installed torch); frames, actions, keyframe flags and instructions
match the source episodes."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from tgm.data.episodes import EpisodeStore
from tgm.data.export import export_demos, frame_actions, frame_state

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from tgm.data.demos import generate_demos

    out = tmp_path_factory.mktemp("demos")
    generate_demos(["open_drawer"], 2, out, image_size=32, workers=1, seed=0)   # two episodes, two instructions
    return out


def _episodes(store):
    st = EpisodeStore(store)
    return [st.load(e) for e in st.entries()]


def test_frame_actions_are_the_next_keyframe_actions():
    acts = np.arange(16, dtype=np.float32).reshape(2, 8)
    a = frame_actions(np.array([2, 4]), acts, 6)
    assert [int(r[0]) for r in a] == [0, 0, 8, 8, 8, 8]     # frames 0-1 -> keyframe 0; 2-5 -> keyframe 1 (last)


def test_robomimic_export_matches_the_episode(store, tmp_path):
    h5py = pytest.importorskip("h5py")
    res = export_demos(store, tmp_path / "demos.hdf5", "robomimic")
    eps = _episodes(store)
    ep = eps[0]
    with h5py.File(res["out"], "r") as f:
        assert f["data"].attrs["total"] == sum(e.num_frames for e in eps) and res["episodes"] == 2
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args["env_name"] == "tgm/OpenDrawer-v0" and env_args["type"] == 2
        g = f["data/demo_0"]
        assert g.attrs["num_samples"] == ep.num_frames and g.attrs["instruction"] == ep.instruction
        np.testing.assert_array_equal(g["obs/front_image"][:], ep.rgb[:, ep.camera_names.index("front")])
        np.testing.assert_allclose(g["obs/wrist_depth"][..., 0], ep.depth[:, ep.camera_names.index("wrist")])
        acts = g["actions"][:]
        # a frame's action is the next keyframe's: at keyframe i (reached), keyframe i + 1's
        np.testing.assert_array_equal(acts[ep.keyframes[:-1]], ep.keyframe_actions[1:])
        np.testing.assert_array_equal(acts[: ep.keyframes[0]], np.repeat(ep.keyframe_actions[:1], ep.keyframes[0], 0))
        assert g["obs/keyframe"][:, 0].nonzero()[0].tolist() == ep.keyframes.tolist()
        assert g["dones"][-1] == 1 and list(f["mask/open_drawer"][:]) == [b"demo_0", b"demo_1"]


def test_lerobot_export_loads_with_lerobot(store, tmp_path):
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except Exception as e:  # noqa: BLE001 - lerobot is an optional extra; it needs a torchvision for this torch
        pytest.skip(f"lerobot 0.4.x not importable here: {type(e).__name__}: {e}")
    res = export_demos(store, tmp_path / "lerobot", "lerobot")
    eps = _episodes(store)
    ep = eps[0]
    ds = LeRobotDataset("tgm/demos", root=res["out"])
    assert ds.num_episodes == 2 and ds.num_frames == sum(e.num_frames for e in eps)
    k = int(ep.keyframes[0])
    item = ds[k]
    assert item["task"] == ep.instruction
    np.testing.assert_allclose(item["action"].numpy(), ep.keyframe_actions[1], atol=1e-6)   # the next keyframe
    front = (item["observation.images.front"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(front, ep.rgb[k, ep.camera_names.index("front")])
    assert bool(item["keyframe"].item())
    last = ds[len(ds) - 1]     # the second episode: its own task, indices continued from the first
    assert last["task"] == eps[1].instruction and int(last["index"]) == len(ds) - 1
    assert int(last["episode_index"]) == 1 and int(last["frame_index"]) == eps[1].num_frames - 1


# ----------------------------------------------------------------------------------------------- LeRobot v3.0 files
# What lerobot 0.4.4 reads (datasets/utils.py, lerobot_dataset.py), checked without lerobot: it needs torchvision
LEROBOT_OWN = ["timestamp", "frame_index", "episode_index", "index", "task_index"]


@pytest.fixture(scope="module")
def lerobot_dir(store, tmp_path_factory):
    return export_demos(store, tmp_path_factory.mktemp("lr") / "ds", "lerobot")


def _read(root, rel):
    return pq.read_table(f"{root}/{rel}")


def test_lerobot_metadata_follows_format_v3(store, lerobot_dir):
    root, eps = lerobot_dir["out"], _episodes(store)
    info = json.loads((Path(root) / "meta" / "info.json").read_text())
    T = [e.num_frames for e in eps]
    assert (info["codebase_version"], info["fps"], info["total_episodes"]) == ("v3.0", 5, 2)
    assert info["total_frames"] == sum(T)
    assert info["total_tasks"] == 2 and info["splits"] == {"train": "0:2"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    feats = info["features"]
    cams = eps[0].camera_names
    assert list(feats)[-5:] == LEROBOT_OWN and all(feats[k] == {"dtype": "int64", "shape": [1], "names": None}
                                                    for k in LEROBOT_OWN[1:])
    assert feats["observation.images.front"] == {"dtype": "image", "shape": [32, 32, 3],
                                                 "names": ["height", "width", "channels"]}
    assert feats["action"]["shape"] == [8] and feats["action"]["names"][-1] == "ignore_collisions"
    assert set(feats) == {f"observation.{m}.{c}" for m in ("images", "depth") for c in cams} | {
        "observation.state", "action", "keyframe", *LEROBOT_OWN}
    data = _read(root, "data/chunk-000/file-000.parquet")
    assert data.column_names == list(feats) and data.num_rows == sum(T)    # lerobot's column order
    hf = json.loads(data.schema.metadata[b"huggingface"])["info"]["features"]
    assert hf["observation.images.front"] == {"_type": "Image"}
    assert hf["keyframe"] == {"dtype": "bool", "_type": "Value"}
    assert hf["observation.depth.wrist"] == {"shape": [32, 32], "dtype": "float32", "_type": "Array2D"}
    assert hf["action"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 8, "_type": "List"}
    assert str(data.schema.field("observation.state").type) == "fixed_size_list<element: float>[8]"
    assert str(data.schema.field("observation.images.front").type) == "struct<bytes: binary, path: string>"
    tasks = pd.read_parquet(Path(root) / "meta" / "tasks.parquet")
    assert list(tasks.index) == [e.instruction for e in eps] and tasks["task_index"].tolist() == [0, 1]
    ep_rows = _read(root, "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r["episode_index"], r["tasks"], r["length"], r["dataset_from_index"], r["dataset_to_index"])
            for r in ep_rows] == [(0, [eps[0].instruction], T[0], 0, T[0]),
                                  (1, [eps[1].instruction], T[1], T[0], sum(T))]
    assert {(r["data/chunk_index"], r["data/file_index"]) for r in ep_rows} == {(0, 0)}
    acts = np.concatenate([frame_actions(e.keyframes, e.keyframe_actions, e.num_frames) for e in eps]).astype(float)
    np.testing.assert_array_equal(ep_rows[1]["stats/action/max"], acts[T[0]:].max(0))
    stats = json.loads((Path(root) / "meta" / "stats.json").read_text())
    assert set(stats) == set(feats) and stats["index"]["max"] == [sum(T) - 1] and stats["action"]["count"] == [sum(T)]
    np.testing.assert_allclose(stats["action"]["mean"], acts.mean(0), rtol=1e-9, atol=1e-12)   # pooled over the
    np.testing.assert_allclose(stats["action"]["std"], acts.std(0), rtol=1e-9, atol=1e-9)       # two episodes
    assert np.asarray(stats["observation.images.front"]["mean"]).shape == (3, 1, 1)


def test_lerobot_frames_match_the_episodes(store, lerobot_dir):
    from PIL import Image   # HF datasets decodes LeRobot's image columns with PIL

    rows, eps, start = _read(lerobot_dir["out"], "data/chunk-000/file-000.parquet").to_pylist(), _episodes(store), 0
    for i, ep in enumerate(eps):
        part, T = rows[start:start + ep.num_frames], ep.num_frames
        assert [r["frame_index"] for r in part] == list(range(T)) and {r["episode_index"] for r in part} == {i}
        assert [r["index"] for r in part] == list(range(start, start + T)) and {r["task_index"] for r in part} == {i}
        np.testing.assert_array_equal([r["timestamp"] for r in part], (np.arange(T) / 5).astype(np.float32))
        for c, cam in enumerate(ep.camera_names):   # PNG: lossless, so exact
            img = np.stack([np.asarray(Image.open(io.BytesIO(r[f"observation.images.{cam}"]["bytes"]))) for r in part])
            np.testing.assert_array_equal(img, ep.rgb[:, c])
            depth = np.array([r[f"observation.depth.{cam}"] for r in part], np.float32)
            np.testing.assert_array_equal(depth, ep.depth[:, c])
        np.testing.assert_array_equal(np.array([r["observation.state"] for r in part], np.float32), frame_state(ep))
        acts = np.array([r["action"] for r in part], np.float32)
        # a frame's action is the next keyframe's: at keyframe i (reached), keyframe i + 1's
        np.testing.assert_array_equal(acts[ep.keyframes[:-1]], ep.keyframe_actions[1:])
        np.testing.assert_array_equal(acts[: ep.keyframes[0]], np.repeat(ep.keyframe_actions[:1], ep.keyframes[0], 0))
        assert np.flatnonzero([r["keyframe"] for r in part]).tolist() == ep.keyframes.tolist()
        assert part[0]["observation.images.front"]["path"] == "frame-000000.png"
        start += T
    assert start == len(rows) == lerobot_dir["frames"]


def test_lerobot_data_files_roll_over(store, tmp_path, monkeypatch):
    from tgm.data import lerobot_format

    monkeypatch.setattr(lerobot_format, "DATA_FILE_MB", 0)    # every episode past the limit: a file each
    root = export_demos(store, tmp_path / "ds", "lerobot")["out"]
    rows = _read(root, "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r["data/chunk_index"], r["data/file_index"]) for r in rows] == [(0, 0), (0, 1)]
    second = _read(root, "data/chunk-000/file-001.parquet")
    assert second["episode_index"].to_pylist() == [1] * rows[1]["length"]
    assert second["index"].to_pylist()[0] == rows[1]["dataset_from_index"] == rows[0]["length"]
