import numpy as np

from tgm.data.keyframes import (
    discover_episode_keyframes,
    discover_keyframes,
    keyframe_agreement,
)
from tgm.data.synthetic import make_episode


def test_gripper_change_and_last_frame():
    g = np.array([1] * 10 + [0] * 10, float)
    v = np.ones((20, 7))
    k = discover_keyframes(g, v)
    assert k.tolist() == [10, 19]


def test_stopped_arm_with_buffer_and_last_pair_rule():
    t = 30
    g = np.ones(t)
    v = np.ones((t, 7))
    v[8:11] = 0.0          # stopped for three frames: only the first counts (buffer of 4)
    v[28] = 0.0            # stop adjacent to the last frame: the second to last keyframe is dropped
    k = discover_keyframes(g, v, stopping_delta=0.1)
    assert k.tolist() == [8, 29]


def test_min_gap_suppresses_close_stops():
    t = 40
    g = np.ones(t)
    v = np.ones((t, 7))
    v[[10, 16]] = 0.0
    assert discover_keyframes(g, v).tolist() == [10, 16, 39]
    assert discover_keyframes(g, v, min_gap=8).tolist() == [10, 39]


def test_heuristic_recovers_synthetic_expert_keyframes():
    ep = make_episode(seed=3, gripper_toggles=(1,), stop_frames=0)
    h = discover_episode_keyframes(ep)
    agg = keyframe_agreement(ep.keyframes, h, tolerance_frames=1)
    assert agg["recall"] == 1.0 and agg["precision"] == 1.0 and agg["f1"] == 1.0
    assert agg["mean_abs_offset"] <= 1.0


def test_agreement_numbers():
    r = keyframe_agreement([10, 20, 30], [11, 21, 50, 60], tolerance_frames=2)
    assert r["matched"] == 2
    assert r["precision"] == 0.5 and abs(r["recall"] - 2 / 3) < 1e-12
    assert abs(r["f1"] - 2 * 0.5 * (2 / 3) / (0.5 + 2 / 3)) < 1e-12
    assert r["mean_offset"] == 1.0 and r["mean_abs_offset"] == 1.0
    assert r["unmatched_expert"] == [30] and r["unmatched_heuristic"] == [50, 60]
    # one-to-one: two heuristic frames near one expert frame match once
    r = keyframe_agreement([10], [9, 11], tolerance_frames=2)
    assert r["matched"] == 1 and r["precision"] == 0.5
