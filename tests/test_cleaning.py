import numpy as np
import pytest

from tgm.config import CleaningConfig, ReplayConfig
from tgm.core.types import Checkers
from tgm.data.cleaning import (
    CURVATURE_PEAK,
    VIA_POINT,
    KeyframePlan,
    clean_keyframes,
    clearance_offset,
    curvature_peak_keyframes,
    ik_retreat,
    motion_saliency_filter,
    via_point_keyframes,
)
from tgm.data.sampling import optimized_samples
from tgm.data.synthetic import make_episode

CFG = CleaningConfig()


def drop_keyframes(ep, keep):
    ep.keyframes = ep.keyframes[keep]
    ep.keyframe_actions = ep.keyframe_actions[keep]
    return ep


# ------------------------------------------------------------------------------------------ motion saliency


def test_saliency_filter_removes_exactly_the_close_samples():
    ep = make_episode(seed=1)
    plan = KeyframePlan.from_episode(ep)
    kp, da = optimized_samples(plan.frames, ep.num_frames, demo_aug_every=2)
    samples = kp + da
    pos = ep.gripper_pose[:, :3]
    thr = 0.05
    dist = {s: np.linalg.norm(pos[s.frame] - plan.actions[s.target_keyframe, :3]) for s in da}
    expected_removed = {s for s, d in dist.items() if d <= thr}
    assert 0 < len(expected_removed) < len(da)
    kept, rep = motion_saliency_filter(samples, pos, plan.actions, CFG.motion_saliency)
    assert set(samples) - set(kept) == expected_removed
    assert all(s in kept for s in kp)           # keyframe samples are never filtered
    assert rep["num_changed"] == len(expected_removed)
    assert rep["demo_aug_before"] - rep["demo_aug_after"] == len(expected_removed)
    off = CFG.motion_saliency.model_copy(update={"enabled": False})
    kept2, rep2 = motion_saliency_filter(samples, pos, plan.actions, off)
    assert kept2 == samples and rep2["status"] == "skipped: disabled"


# ---------------------------------------------------------------------------------------------- IK retreat


def test_ik_retreat_moves_boundary_keyframe_alpha_along_approach():
    ep = make_episode(keyframe_positions=[[0.0, 0.0, 0.2], [0.24, 0.0, 0.2], [0.0, 0.1, 0.2]],
                      frames_per_segment=[10, 20, 10])
    def feasible(p, q):
        return p[0] < 0.25              # workspace limit at x = 0.25

    plan = KeyframePlan.from_episode(ep)
    new, rep = ik_retreat(ep, plan, CFG.ik_retreat, feasible)
    assert rep["status"] == "applied" and rep["num_changed"] == 1
    ch = rep["changes"][0]
    assert ch["keyframe"] == 1 and ch["result"] == "retreated"
    alpha = CFG.ik_retreat.alpha
    np.testing.assert_allclose(new.actions[1, :3], [alpha * 0.24, 0.0, 0.2], atol=1e-6)
    assert new.frames[1] == plan.frames[0] + round(alpha * 20)
    np.testing.assert_array_equal(new.actions[[0, 2]], plan.actions[[0, 2]])
    assert new.actions[1, 6] == plan.actions[1, 6] and new.actions[1, 7] == plan.actions[1, 7]
    assert new.modified[1] == "ik_retreat"
    # untouched input; no checker -> skipped
    assert plan.actions[1, 0] == pytest.approx(0.24)
    _, rep = ik_retreat(ep, plan, CFG.ik_retreat, None)
    assert rep["status"] == "skipped: no checker" and rep["num_changed"] == 0


# ---------------------------------------------------------------------------------------------- via points


def box_collides(lo, hi, n=200):
    lo, hi = np.asarray(lo), np.asarray(hi)

    def collides(p0, p1):
        t = np.linspace(0, 1, n)[:, None]
        pts = np.asarray(p0) + t * (np.asarray(p1) - np.asarray(p0))
        return bool(np.any(np.all((pts >= lo) & (pts <= hi), axis=1)))
    return collides


OBSTACLE = box_collides([0.08, -0.05, -0.01], [0.12, 0.05, 0.15])


def test_via_point_from_demonstrated_trajectory():
    # the demonstration arcs over the obstacle through (0.1, 0, 0.3); the expert annotated only A and C
    ep = make_episode(keyframe_positions=[[0.0, 0.0, 0.1], [0.1, 0.0, 0.3], [0.2, 0.0, 0.1]],
                      frames_per_segment=[8, 10, 10])
    high_frame = int(ep.keyframes[1])
    ep = drop_keyframes(ep, [0, 2])
    plan = KeyframePlan.from_episode(ep)
    new, rep = via_point_keyframes(ep, plan, CFG.via_points, OBSTACLE)
    assert rep["num_changed"] == 1 and rep["changes"][0]["result"] == "demonstrated"
    assert len(new) == 3 and new.sources == ["expert", VIA_POINT, "expert"]
    assert new.frames[1] == high_frame
    np.testing.assert_allclose(new.actions[1, :3], [0.1, 0.0, 0.3], atol=1e-6)
    assert not OBSTACLE(new.actions[0, :3], new.actions[1, :3])
    assert not OBSTACLE(new.actions[1, :3], new.actions[2, :3])
    assert new.actions[1, 6] == new.actions[0, 6]        # gripper state unchanged during the motion
    assert new.actions[1, 7] == plan.actions[1, 7]
    _, rep = via_point_keyframes(ep, plan, CFG.via_points, None)
    assert rep["status"] == "skipped: no checker"


def test_via_point_lifted_when_demo_goes_through_obstacle():
    ep = make_episode(keyframe_positions=[[0.0, 0.0, 0.1], [0.2, 0.0, 0.1]], frames_per_segment=[8, 20])
    plan = KeyframePlan.from_episode(ep)
    new, rep = via_point_keyframes(ep, plan, CFG.via_points, OBSTACLE)
    assert rep["num_changed"] == 1
    ch = rep["changes"][0]
    assert ch["result"].startswith("lifted")
    v = new.actions[1, :3]
    assert v[2] > 0.1 + CFG.via_points.clearance_m - 1e-6
    assert not OBSTACLE(plan.actions[0, :3], v) and not OBSTACLE(v, plan.actions[1, :3])
    assert plan.frames[0] < new.frames[1] < plan.frames[1]


# ---------------------------------------------------------------------------------------- curvature peaks


def test_curvature_peaks_on_zigzag_wipe():
    corners = [[0.0, -0.1, 0.02], [0.15, -0.05, 0.02], [0.0, 0.0, 0.02], [0.15, 0.05, 0.02], [0.0, 0.1, 0.02]]
    ep = make_episode(task="wipe_desk", keyframe_positions=corners, frames_per_segment=[10, 12, 12, 12, 12])
    corner_frames = ep.keyframes[1:4].tolist()
    ep = drop_keyframes(ep, [0, 4])                 # the expert annotated only the start and end of the wipe
    plan = KeyframePlan.from_episode(ep)
    new, rep = curvature_peak_keyframes(ep, plan, CFG.curvature_peaks)
    assert rep["num_changed"] == 3 and rep["on_straight_segments"] == 0      # the synthetic wipe is a planned move
    straight = drop_keyframes(make_episode(task="wipe_desk", keyframe_positions=corners, ignore_collisions=[1] * 5,
                                           frames_per_segment=[10, 12, 12, 12, 12]), [0, 4])
    _, rep_s = curvature_peak_keyframes(straight, KeyframePlan.from_episode(straight), CFG.curvature_peaks)
    assert rep_s["on_straight_segments"] == rep_s["num_changed"] == 3 and all(c["straight"] for c in rep_s["changes"])
    inserted = [int(f) for f, s in zip(new.frames, new.sources) if s == CURVATURE_PEAK]
    assert len(inserted) == 3
    for f, c in zip(sorted(inserted), corner_frames):
        assert abs(f - c) <= 1
    assert np.all(np.diff(new.frames) > 0)
    other = make_episode(task="stack_blocks", keyframe_positions=corners, frames_per_segment=[10, 12, 12, 12, 12])
    _, rep = curvature_peak_keyframes(drop_keyframes(other, [0, 4]), KeyframePlan.from_episode(other),
                                      CFG.curvature_peaks)
    assert rep["status"].startswith("skipped: task") and rep["num_changed"] == 0
    capped = CFG.curvature_peaks.model_copy(update={"max_points": 2})
    new2, rep2 = curvature_peak_keyframes(ep, plan, capped)
    assert rep2["num_changed"] == 2 and len(new2) == len(plan) + 2


# -------------------------------------------------------------------------------------- clearance offset


def test_clearance_offset_raises_only_low_targets():
    ep = make_episode(keyframe_positions=[[0.0, 0.0, 0.2], [0.0, 0.0, 0.004], [0.1, 0.0, 0.05], [0.1, 0.0, 0.0099]])
    plan = KeyframePlan.from_episode(ep)
    new, rep = clearance_offset(ep, plan, CFG.clearance_offset)
    assert rep["num_changed"] == 2
    np.testing.assert_allclose(new.actions[:, 2], [0.2, 0.012, 0.05, 0.0179], atol=1e-6)
    np.testing.assert_array_equal(new.actions[:, :2], plan.actions[:, :2])
    off = CFG.clearance_offset.model_copy(update={"enabled": False})
    assert clearance_offset(ep, plan, off)[1]["status"] == "skipped: disabled"


def test_clean_keyframes_pipeline_reports_every_remedy():
    ep = make_episode(keyframe_positions=[[0.0, 0.0, 0.1], [0.24, 0.0, 0.1], [0.24, 0.0, 0.004]])
    checkers = Checkers(ik_feasible=lambda p, q: p[0] < 0.25, segment_collides=lambda a, b: False)
    plan, reports = clean_keyframes(ep, CFG, checkers)
    names = [r["remedy"] for r in reports]
    assert names == ["ik_retreat", "curvature_peaks", "via_points", "clearance_offset"]
    assert all("status" in r and "changes" in r for r in reports)
    assert np.all(np.diff(plan.frames) > 0)
    plan0, reports0 = clean_keyframes(ep, CFG, None)
    assert [r["status"] for r in reports0][0] == "skipped: no checker"
    assert ReplayConfig().cleaning.clearance_offset.offset_m == 0.008   # the paper's 0.8 cm (Sec. III-A)


# ---------------------------------------------------------------------------------- one remedy off per variant


def _leaves(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_leaves(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


@pytest.mark.parametrize("preset", ["smoke", "quick"])
def test_each_wo_remedy_variant_is_full_with_one_remedy_off(preset):
    from tgm.config import REMEDY_VARIANTS, VARIANTS, load_config

    assert VARIANTS[:6] == ("full", "wo_ctm", "wo_itm", "wo_cib", "depth_branch", "baseline")
    assert set(REMEDY_VARIANTS) <= set(VARIANTS)
    full = _leaves(load_config(preset, "full").model_dump(mode="json"))
    assert full["replay.checkers"] == "sim" and full["replay.clean"]       # full runs all five remedies
    remedies = {"wo_motion_saliency", "wo_ik_retreat", "wo_via_points", "wo_curvature_peaks", "wo_clearance_offset"}
    assert set(REMEDY_VARIANTS) == remedies
    for v in REMEDY_VARIANTS:
        cfg = _leaves(load_config(preset, v).model_dump(mode="json"))
        diff = {k for k in full if k != "variant" and cfg[k] != full[k]}
        assert diff == {f"replay.cleaning.{v[3:]}.enabled"}, (v, diff)
        assert full[f"replay.cleaning.{v[3:]}.enabled"] is True and cfg[f"replay.cleaning.{v[3:]}.enabled"] is False
