"""Replay built from real simulator demos (a couple of short slide_block episodes)."""
import numpy as np
import pytest

pytest.importorskip("pybullet")

from tgm.config import ReplayConfig  # noqa: E402
from tgm.data.keyframes import store_keyframe_agreement  # noqa: E402
from tgm.data.replay.build import build_replay  # noqa: E402
from tgm.data.replay.reader import ReplayBuffer  # noqa: E402
from tgm.data.sampling import conventional_count  # noqa: E402

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def sim_demos(tmp_path_factory):
    from tgm.data.demos import generate_demos

    root = tmp_path_factory.mktemp("sim_demos")
    generate_demos(["slide_block_to_color_target"], 2, root, seed=0, workers=1, image_size=32, progress=False)
    return root


def test_replays_from_sim_demos(sim_demos, tmp_path):
    from tgm.data.episodes import EpisodeStore

    store = EpisodeStore(sim_demos)
    eps = [store.load(e, frames=False) for e in store.entries()]
    cfg = dict(demo_aug_every=3, max_points=512)
    mc = build_replay(sim_demos, ReplayConfig(strategy="conventional", clean=False, **cfg), tmp_path / "c")
    mo = build_replay(sim_demos, ReplayConfig(strategy="optimized", **cfg), tmp_path / "o")
    assert mc["num_samples"] == sum(conventional_count(e.keyframes, 3) for e in eps)
    assert mo["num_unique_pairs"] == mo["num_samples"] and mo["bytes_on_disk"] < mc["bytes_on_disk"]
    buf = ReplayBuffer(tmp_path / "o")
    s = buf[0]
    assert 0 < len(s["points"]) <= 512
    assert np.percentile(s["points"][:, 2], 5) > -0.02      # the table (z = 0) and what stands on it
    assert s["action"][7] == eps[0].keyframe_actions[s["target_keyframe"], 7]
    agg = store_keyframe_agreement(sim_demos, tolerance_frames=2)
    assert agg["tasks"]["slide_block_to_color_target"]["episodes"] == 2
