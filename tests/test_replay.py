import json
from pathlib import Path

import numpy as np
import pytest

from tgm.config import ReplayConfig
from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.types import Checkers
from tgm.data.episodes import CorruptEpisodeError
from tgm.core.pointcloud import depth_to_points, fuse_cameras
from tgm.data.replay.build import ReplayBuildError, build_replay, replay_summary
from tgm.data.replay.compare import compare_replays
from tgm.data.replay.format import decode_xyz, encode_xyz
from tgm.data.replay.reader import ReplayBuffer
from tgm.data.sampling import (
    CyclicAlternatingSampler,
    TaskBalancedSampler,
    TaskUniformSampler,
    UniformSampler,
    conventional_count,
    optimized_count,
)
from tgm.data.synthetic import make_episode, top_down_camera, write_store

# synthetic episodes have no simulator scene: no physics checkers (the sim ones: tests/test_checks_sim.py)
CONV = ReplayConfig(strategy="conventional", clean=False, demo_aug_every=5, max_points=64, chunk_size=16,
                    checkers="none")
OPT = ReplayConfig(strategy="optimized", clean=True, demo_aug_every=5, max_points=64, chunk_size=16,
                   checkers="none")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos")
    eps = [make_episode("task_a", s, ignore_collisions=[0, 1, 0, 1]) for s in range(3)]
    eps += [make_episode("task_b", 10 + s, gripper_toggles=(1,), variation=1) for s in range(2)]
    write_store(root, eps)
    return root, eps


@pytest.fixture(scope="module")
def built(demos, tmp_path_factory):
    root, _ = demos
    out = tmp_path_factory.mktemp("replays")
    mc = build_replay(root, CONV, out / "conv")
    mo = build_replay(root, OPT, out / "opt")
    return out, mc, mo


def test_pointcloud_backprojection_pixel_offset():
    k, e = top_down_camera(center_xy=(0.1, 0.0), height=1.0, size=8)
    depth = np.ones((8, 8), np.float32)
    p = depth_to_points(depth, k, e).reshape(8, 8, 3)
    np.testing.assert_allclose(p[..., 2], 0.0, atol=1e-6)
    f = k[0, 0]
    # OpenCV: pixel (u=3, v=2) back-projects at x_cam = (3 - cx)/f, y_cam = (2 - cy)/f (cx = 4, cy = 3); y = -y_cam
    np.testing.assert_allclose(p[2, 3, :2], [0.1 + (3 - 4) / f, -(2 - 3) / f], atol=1e-6)
    half = depth_to_points(depth, k, e, pixel_offset=(0.5, 0.5)).reshape(8, 8, 3)
    np.testing.assert_allclose(half[2, 3, :2], [0.1 + (3.5 - 4) / f, -(2.5 - 3) / f], atol=1e-6)
    depth[0, 0] = 0.0
    depth[0, 1] = np.nan
    rgb = np.full((1, 8, 8, 3), 7, np.uint8)
    xyz, col = fuse_cameras(rgb, depth[None], k[None], e[None], SCENE_BOUNDS)
    assert xyz.shape[0] == col.shape[0] <= 62 and xyz.dtype == np.float32 and col.dtype == np.uint8
    b = np.asarray(SCENE_BOUNDS)
    assert np.all(xyz >= b[:3]) and np.all(xyz <= b[3:])


def test_xyz_quantisation_error():
    rng = np.random.default_rng(0)
    b = np.asarray(SCENE_BOUNDS)
    x = (rng.random((1000, 3)) * (b[3:] - b[:3]) + b[:3]).astype(np.float32)
    assert np.abs(decode_xyz(encode_xyz(x, "int16"), "int16") - x).max() < 1e-5
    assert np.abs(decode_xyz(encode_xyz(x, "float16"), "float16") - x).max() < 5e-4


def test_counts_match_closed_forms(demos, built):
    _, eps = demos
    _, mc, mo = built
    assert mc["num_samples"] == sum(conventional_count(e.keyframes, 5) for e in eps)
    assert mc["num_samples"] == mc["closed_form_counts"]["conventional_closed_form"]
    assert mc["num_observations"] == mc["num_samples"]                # one copy per sample
    assert mc["num_unique_pairs"] < mc["num_samples"]
    assert mo["num_unique_pairs"] == mo["num_samples"]                # no duplicates
    removed = mo["cleaning"]["remedies"]["motion_saliency"]["num_changed"]
    assert mo["num_samples"] == sum(optimized_count(e.keyframes, 5)["total"] for e in eps) - removed
    assert mo["num_observations"] <= mo["num_samples"]
    assert mo["counts_per_kind"]["keyframe"] == sum(len(e.keyframes) for e in eps)
    assert sum(mc["counts_per_task"].values()) == mc["num_samples"]
    assert sum(mo["temporal_histogram"]) == mo["num_samples"]
    assert mc["temporal_histogram"] == sorted(mc["temporal_histogram"])   # later keyframes over-represented
    assert mo["bytes_on_disk"] < mc["bytes_on_disk"]
    for m in (mc, mo):
        assert m["bytes_on_disk"] == sum(f["bytes"] for f in m["files"])
        json.dumps(m)
    s = replay_summary(mo)
    assert s["num_samples"] == mo["num_samples"] and "motion_saliency" in s["cleaning"]


def test_reader_samples(demos, built):
    _, eps = demos
    out, mc, mo = built
    by_name = {}
    for e in eps:
        by_name[f"{e.task}_seed{e.seed:07d}.npz"] = e
    for name in ("conv", "opt"):
        buf = ReplayBuffer(out / name)
        assert len(buf) == buf.manifest["num_samples"]
        seen_pairs = set()
        for i in range(len(buf)):
            s = buf[i]
            assert s["points"].dtype == np.float32 and s["points"].shape[1] == 3
            assert s["rgb"].dtype == np.uint8 and s["rgb"].shape == s["points"].shape
            assert 0 < s["points"].shape[0] <= 64
            assert s["action"].dtype == np.float32 and s["action"].shape == (8,)
            assert s["kind"] in ("keyframe", "demo_aug")
            ep = by_name[s["episode"]]
            assert s["task"] == ep.task and s["instruction"] == ep.instruction
            # the target is the keyframe after the observation frame; ignore-collisions of the motion into it
            j = s["target_keyframe"]
            assert s["frame"] < ep.keyframes[j] and (j == 0 or s["frame"] >= ep.keyframes[j - 1])
            assert s["action"][7] == ep.keyframe_actions[j, 7]
            if name == "conv":
                np.testing.assert_array_equal(s["action"], ep.keyframe_actions[j])
            seen_pairs.add((s["episode"], s["frame"], j))
        if name == "opt":
            assert len(seen_pairs) == len(buf)
        with pytest.raises(IndexError):
            buf[len(buf)]
    # a point cloud equals the fused cameras within the quantisation step
    buf = ReplayBuffer(out / "opt")
    s = buf[0]
    ep = by_name[s["episode"]]
    xyz, _ = fuse_cameras(ep.rgb[s["frame"]], ep.depth[s["frame"]], ep.intrinsics, ep.extrinsics[s["frame"]])
    d = np.linalg.norm(s["points"][:, None] - xyz[None], axis=2).min(axis=1)
    assert d.max() < 2e-5


def test_ignore_collisions_label_is_the_target_motions(tmp_path):
    ep = make_episode(ignore_collisions=[1, 0, 1, 0])
    ep.ignore_collisions[:] = 1 - ep.ignore_collisions   # per-frame flags disagree on purpose
    write_store(tmp_path / "d", [ep])
    for cfg in (CONV, OPT):
        build_replay(tmp_path / "d", cfg, tmp_path / cfg.strategy)
        buf = ReplayBuffer(tmp_path / cfg.strategy)
        for i in range(len(buf)):
            s = buf[i]
            assert s["action"][7] == [1, 0, 1, 0][s["target_keyframe"]]


def test_pools_and_samplers(built):
    out, _, _ = built
    opt, conv = ReplayBuffer(out / "opt"), ReplayBuffer(out / "conv")
    pools = opt.pools()
    assert len(pools["keyframe"]) + len(pools["demo_aug"]) == len(opt)
    assert all(opt[i]["kind"] == "demo_aug" for i in pools["demo_aug"][:5])
    s = opt.sampler(4, num_batches=6)
    assert isinstance(s, CyclicAlternatingSampler)
    batches = list(s)
    assert len(batches) == 6
    assert np.isin(batches[0], pools["keyframe"]).all() and np.isin(batches[1], pools["demo_aug"]).all()
    assert isinstance(conv.sampler(4), UniformSampler)
    bal = opt.sampler(4, task_balance="task")
    assert isinstance(bal, TaskBalancedSampler)
    draws = np.concatenate([bal.next_batch() for _ in range(30)])
    counts = np.bincount(opt.columns["task"][draws])
    assert counts.min() == counts.max()                      # every task drawn equally often
    conv_bal = conv.sampler(4, task_balance="task")          # the baseline honours task balance too (RVT-2's
    assert isinstance(conv_bal, TaskUniformSampler)          # task-uniform draws)
    counts = np.bincount(conv.columns["task"][np.concatenate([conv_bal.next_batch() for _ in range(30)])])
    assert counts.min() == counts.max()
    assert len(opt.indices(task="task_b")) == opt.manifest["counts_per_task"]["task_b"]
    import pickle
    clone = pickle.loads(pickle.dumps(opt))
    np.testing.assert_array_equal(clone[3]["points"], opt[3]["points"])


def test_determinism_same_bytes(demos, tmp_path):
    root, _ = demos
    m1 = build_replay(root, OPT, tmp_path / "r1")
    m2 = build_replay(root, OPT, tmp_path / "r2")
    assert m1["output_hash"] == m2["output_hash"] and m1["content_hash"] == m2["content_hash"]
    for f in m1["files"]:
        assert (tmp_path / "r1" / f["path"]).read_bytes() == (tmp_path / "r2" / f["path"]).read_bytes()
    m3 = build_replay(root, OPT.model_copy(update={"seed": 1}), tmp_path / "r3")
    assert m3["output_hash"] != m1["output_hash"]
    # rebuilding into an existing folder replaces it whole
    m4 = build_replay(root, OPT, tmp_path / "r1")
    assert m4["output_hash"] == m1["output_hash"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_corrupt_and_missing_demos_named(demos, tmp_path):
    _, eps = demos
    root = tmp_path / "demos"
    write_store(root, eps[:2])
    victim = sorted(root.glob("*.npz"))[1]
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptEpisodeError, match=victim.name):
        build_replay(root, OPT, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    victim.unlink()
    with pytest.raises(CorruptEpisodeError, match=f"missing.*{victim.name}"):
        build_replay(root, OPT, tmp_path / "out")
    with pytest.raises(ReplayBuildError, match="does not exist"):
        build_replay(tmp_path / "nope", OPT, tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReplayBuildError, match="index.json"):
        build_replay(tmp_path / "empty", OPT, tmp_path / "out")


def test_checkers_plumbed_through_build(tmp_path):
    ep = make_episode("t", 0, keyframe_positions=[[0.0, 0.0, 0.2], [0.24, 0.0, 0.2], [0.0, 0.1, 0.004]],
                      frames_per_segment=[10, 20, 10])
    write_store(tmp_path / "d", [ep])
    calls = []

    def factory(episode):
        calls.append(episode.seed)
        return Checkers(ik_feasible=lambda p, q: p[0] < 0.25, segment_collides=lambda a, b: False)

    m = build_replay(tmp_path / "d", OPT, tmp_path / "r", checkers=factory)
    rem = m["cleaning"]["remedies"]
    assert calls == [0]
    assert rem["ik_retreat"]["num_changed"] == 1 and rem["clearance_offset"]["num_changed"] == 1
    assert rem["via_points"]["status"] == {"applied": 1}
    assert "t_seed0000000.npz" in m["cleaning"]["modified_plans"]
    buf = ReplayBuffer(tmp_path / "r")
    targets = {buf[i]["target_keyframe"]: buf[i]["action"] for i in range(len(buf))}
    assert targets[1][0] == pytest.approx(0.85 * 0.24, abs=1e-6)
    assert targets[2][2] == pytest.approx(0.012, abs=1e-6)
    m2 = build_replay(tmp_path / "d", OPT, tmp_path / "r2")
    assert m2["cleaning"]["remedies"]["ik_retreat"]["status"] == {"skipped: no checker": 1}
    assert m2["content_hash"] != m["content_hash"]


def test_compare_replays_png(built, tmp_path):
    out, mc, mo = built
    res = compare_replays(out / "conv", out / "opt", tmp_path / "cmp.png")
    assert Path(res["png"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {r["metric"]: r for r in res["rows"]}
    assert rows["num_samples"]["a"] == mc["num_samples"] and rows["num_samples"]["b"] == mo["num_samples"]
    assert rows["duplicate_samples"]["b"] == 0 and rows["duplicate_samples"]["a"] > 0
    assert rows["bytes_on_disk"]["b_over_a"] < 1
    assert "bytes_on_disk" in res["table"]
    json.dumps(res)


def test_optimized_storage_fraction_on_long_episodes(tmp_path):
    # RLBench-like lengths: 10 keyframes over ~200 frames, N = 10, 4 cameras of 16 px
    kp = [[0.05 * (j % 5), 0.04 * (j % 3), 0.05 + 0.02 * (j % 4)] for j in range(10)]
    eps = [make_episode("long", s, keyframe_positions=kp, frames_per_segment=[20] * 10, size=16, cameras=4)
           for s in range(2)]
    write_store(tmp_path / "d", eps)
    cfg = dict(demo_aug_every=10, max_points=256, checkers="none")
    mc = build_replay(tmp_path / "d", ReplayConfig(strategy="conventional", clean=False, **cfg), tmp_path / "c")
    mo = build_replay(tmp_path / "d", ReplayConfig(strategy="optimized", clean=True, **cfg), tmp_path / "o")
    assert mc["num_samples"] == 2 * sum(2 * (j + 1) for j in range(10))          # (L/N) K (K+1) / 2 per episode
    ratio = mo["bytes_observations"] / mc["bytes_observations"]     # conventional: per-camera images
    assert ratio < 0.05, ratio
    # sampling alone (the same compact layout for both): the de-duplication's share
    mcc = build_replay(tmp_path / "d", ReplayConfig(strategy="conventional", clean=False,
                                                    observation_layout="compact", **cfg), tmp_path / "cc")
    sampling = mo["bytes_observations"] / mcc["bytes_observations"]
    assert sampling < 0.2, sampling
    assert mcc["num_samples"] == mc["num_samples"] and mcc["bytes_on_disk"] < mc["bytes_on_disk"]


def test_layouts_resolve_and_readers_agree(demos, tmp_path):
    """per_camera_images and compact layouts of the same samples read back as the same sample dicts."""
    from tgm.data.replay.format import resolve_layout

    root, eps = demos
    assert resolve_layout(CONV) == "per_camera_images" and resolve_layout(OPT) == "compact"
    bufs, ms = {}, {}
    for lay in ("per_camera_images", "compact"):
        for strat in ("conventional", "optimized"):
            cfg = (CONV if strat == "conventional" else OPT).model_copy(update={"observation_layout": lay})
            ms[strat, lay] = build_replay(root, cfg, tmp_path / f"{strat}_{lay}")
            bufs[strat, lay] = ReplayBuffer(tmp_path / f"{strat}_{lay}")
            assert bufs[strat, lay].layout == lay and ms[strat, lay]["storage"]["observation_layout"] == lay
            assert ms[strat, lay]["storage"]["compressed"] is False
    c, h, w = eps[0].depth.shape[1:]
    for strat in ("conventional", "optimized"):
        a, b = bufs[strat, "per_camera_images"], bufs[strat, "compact"]
        assert len(a) == len(b)
        np.testing.assert_array_equal(a.columns["obs_index"], b.columns["obs_index"])
        for i in range(len(a)):
            sa, sb = a[i], b[i]
            assert sa.keys() == sb.keys()
            np.testing.assert_array_equal(sa["rgb"], sb["rgb"])                 # same pixels, same order
            np.testing.assert_allclose(sa["points"], sb["points"], atol=2e-5)   # int16 quantisation only
            for k in sa:
                if k not in ("points", "rgb"):
                    np.testing.assert_array_equal(np.asarray(sa[k]), np.asarray(sb[k]))
        img = a.camera_images(0)
        assert img["rgb"].shape == (c, 3, h, w) and img["rgb"].dtype == np.uint8
        assert img["pcd"].shape == (c, 3, h, w) and img["pcd"].dtype == np.float32
        s0 = a[0]
        ep = next(e for e in eps if f"{e.task}_seed{e.seed:07d}.npz" == s0["episode"])
        np.testing.assert_array_equal(img["rgb"].transpose(0, 2, 3, 1), ep.rgb[s0["frame"]])
        np.testing.assert_array_equal(img["low_dim"][1:8], ep.gripper_pose[s0["frame"]])
        with pytest.raises(ValueError, match="not per-camera images"):
            b.camera_images(0)
    # bytes: the per-camera layout is the bigger one; the computed other-layout bytes match the measured ones
    for strat in ("conventional", "optimized"):
        mi, mc_ = ms[strat, "per_camera_images"], ms[strat, "compact"]
        assert mi["bytes_on_disk"] > mc_["bytes_on_disk"]
        for m in (mi, mc_):
            est = m["storage"]["observation_data_bytes_by_layout"]
            other = mc_ if m is mi else mi
            lay = other["storage"]["observation_layout"]
            assert est[lay] == other["storage"]["observation_data_bytes_by_layout"][lay]
            own = m["storage"]["observation_data_bytes_by_layout"][m["storage"]["observation_layout"]]
            assert 0.9 * m["bytes_observations"] < own <= m["bytes_observations"]
    conv_img = ms["conventional", "per_camera_images"]["bytes_on_disk"]
    conv_cmp = ms["conventional", "compact"]["bytes_on_disk"]
    opt_cmp = ms["optimized", "compact"]["bytes_on_disk"]
    assert opt_cmp / conv_img < opt_cmp / conv_cmp < 1        # overall = sampling-only x layout
    # pickled per-camera buffers read the same
    import pickle
    clone = pickle.loads(pickle.dumps(bufs["optimized", "per_camera_images"]))
    np.testing.assert_array_equal(clone[2]["points"], bufs["optimized", "per_camera_images"][2]["points"])
