"""Demo export: robomimic's HDF5 layout read back with h5py, and a LeRobotDataset read back with lerobot itself;
frames, actions, keyframe flags and instructions match the source episode."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tgm.data.episodes import EpisodeStore
from tgm.data.export import export_demos, frame_actions

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from tgm.data.demos import generate_demos

    out = tmp_path_factory.mktemp("demos")
    generate_demos(["open_drawer"], 1, out, image_size=32, workers=1, seed=0)
    return out


def test_frame_actions_are_the_next_keyframe_actions():
    acts = np.arange(16, dtype=np.float32).reshape(2, 8)
    a = frame_actions(np.array([2, 4]), acts, 6)
    assert [int(r[0]) for r in a] == [0, 0, 8, 8, 8, 8]     # frames 0-1 -> keyframe 0; 2-5 -> keyframe 1 (last)


def test_robomimic_export_matches_the_episode(store, tmp_path):
    h5py = pytest.importorskip("h5py")
    res = export_demos(store, tmp_path / "demos.hdf5", "robomimic")
    ep = EpisodeStore(store).load(EpisodeStore(store).entries()[0])
    with h5py.File(res["out"], "r") as f:
        assert f["data"].attrs["total"] == ep.num_frames and res["episodes"] == 1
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
        assert g["dones"][-1] == 1 and list(f["mask/open_drawer"][:]) == [b"demo_0"]


def test_lerobot_export_loads_with_lerobot(store, tmp_path):
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except Exception as e:  # noqa: BLE001 - lerobot is an optional extra; it needs a torchvision for this torch
        pytest.skip(f"lerobot 0.4.x not importable here: {type(e).__name__}: {e}")
    res = export_demos(store, tmp_path / "lerobot", "lerobot")
    ep = EpisodeStore(store).load(EpisodeStore(store).entries()[0])
    ds = LeRobotDataset("tgm/demos", root=res["out"])
    assert ds.num_episodes == 1 and ds.num_frames == ep.num_frames
    k = int(ep.keyframes[0])
    item = ds[k]
    assert item["task"] == ep.instruction
    np.testing.assert_allclose(item["action"].numpy(), ep.keyframe_actions[1], atol=1e-6)   # the next keyframe
    front = (item["observation.images.front"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(front, ep.rgb[k, ep.camera_names.index("front")])
    assert bool(item["keyframe"].item())
