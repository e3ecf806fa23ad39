"""PyBullet checkers for the cleaning remedies (tgm.sim.checks) against real rebuilt scenes."""
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pybullet")

from tgm.config import ReplayConfig  # noqa: E402
from tgm.core.geometry import euler_to_quat
from tgm.sim.checks import SceneChecker, scene_checkers, scene_env  # noqa: E402

pytestmark = pytest.mark.integration

DOWN = np.asarray(euler_to_quat((np.pi, 0.0, 0.0)))


def _fake_episode(task="stack_blocks", seed=0, grasp=None, frames=20):
    """An episode header without frames: the checkers need task, seed, perturbation, the gripper path and
    the expert keyframes. ``grasp``: a position where the gripper closes at frame 5 and stays closed."""
    pos = np.tile([0.0, 0.0, 0.4], (frames, 1))
    open_ = np.ones(frames, np.float32)
    if grasp is not None:
        pos[5:] = grasp
        open_[5:] = 0.0
    pose = np.concatenate([pos, np.tile(DOWN, (frames, 1))], axis=1).astype(np.float32)
    return SimpleNamespace(task=task, seed=seed, perturbation=None, gripper_pose=pose, gripper_open=open_,
                           keyframe_actions=np.zeros((0, 8), np.float32))


def test_ik_and_segment_checks_in_a_real_scene():
    ep = _fake_episode()
    sc = SceneChecker(ep)
    w = sc.world
    assert sc.ik_feasible([0.1, 0.0, 0.2], DOWN) and sc.ik_feasible([0.1, 0.0, 0.2], DOWN)   # repeatable
    assert not sc.ik_feasible([1.2, 0.0, 0.2], DOWN)                   # far beyond the arm
    assert sc.ik_feasible([0.1, 0.0, -0.02], DOWN)                     # in the table: asked at the floor
    block = w.objects["block_0"]
    bp, _ = w.pose("block_0")
    # the motion layer lifts 6 cm over the 4.5 cm block: the planned path is free, the straight line is not
    a, b = bp + [-0.2, 0.0, 0.01], bp + [0.2, 0.0, 0.01]
    line = SceneChecker(ep, path="straight")
    assert line.segment_collides(a, b) and "block_0" in line.obstacles(a, b)
    assert not line.segment_collides(a + [0, 0, 0.3], b + [0, 0, 0.3])
    assert not sc.segment_collides(a, b) and not sc.obstacles(a, b)
    pts, along = sc.sweep(a, b)
    assert pts[:, 2].max() == pytest.approx(bp[2] + 0.07) and along[-1] == pytest.approx(0.4 + 2 * 0.06)
    # a wall taller than the lift between the two ends: the planned path collides too
    import pybullet as pb

    half = [0.01, 0.1, 0.15]
    wall = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=sc.c), -1,
                              [float(bp[0]) + 0.1, float(bp[1]), 0.15], physicsClientId=sc.c)
    sc.bodies.append(wall)
    try:
        assert sc.segment_collides(a, b) and str(wall) in sc.obstacles(a, b)
    finally:
        sc.bodies.remove(wall)
        pb.removeBody(wall, physicsClientId=sc.c)
    with pytest.raises(ValueError, match="planned"):
        SceneChecker(ep, path="curved")
    # ending on the block (a grasp) is not a collision with it; skimming the table top is not either
    far = bp + [0.0, 0.0, 0.25]
    assert "block_0" not in sc.obstacles(far, bp)
    plate, _ = w.pose("target_plate")
    assert not sc.obstacles(plate + [-0.03, 0.0, 0.012], plate + [0.03, 0.0, 0.012])   # plate top at 0.004
    # the carried block is no obstacle: the gripper closes on block_0 at frame 5
    sc2 = SceneChecker(_fake_episode(grasp=bp))
    assert [t[:3] for t in sc2._timeline] == [(5, None, block.body)]
    assert sc2.state_at(2) is None and sc2.state_at(10) == block.body
    sc3 = SceneChecker(_fake_episode(grasp=bp), path="straight")
    assert sc3.segment_collides(a, b, carried=None)
    if line.obstacles(a, b) == ["block_0"]:
        assert not sc3.segment_collides(a, b, carried=block.body)
    assert scene_env("stack_blocks") is sc.env                         # one env per (task, perturbation)


def test_build_replay_with_sim_checkers(tmp_path):
    from tgm.data.demos import generate_demos

    generate_demos(["stack_blocks"], 1, tmp_path / "d", seed=0, workers=1, image_size=16, progress=False)
    cfg = ReplayConfig(strategy="optimized", demo_aug_every=5, max_points=256)
    from tgm.data.replay.build import build_replay as build

    m = build(tmp_path / "d", cfg, tmp_path / "r", checkers="sim")
    rem = m["cleaning"]["remedies"]
    assert rem["ik_retreat"]["status"] == {"applied": 1} and rem["via_points"]["status"] == {"applied": 1}
    assert m["inputs"]["checkers"] == "scene_checkers"

    def untimed(r):
        return {k: v for k, v in r.items() if k != "check_seconds"}

    assert cfg.checkers == "sim"                                                   # the default: full runs all five
    m2 = build(tmp_path / "d", cfg, tmp_path / "r2")
    assert untimed(m2["cleaning"]["remedies"]["via_points"]) == untimed(rem["via_points"])   # same result
    m3 = build(tmp_path / "d", cfg.model_copy(update={"checkers": "none"}), tmp_path / "r3")
    assert m3["cleaning"]["remedies"]["via_points"]["status"] == {"skipped: no checker": 1}
    # every inserted via-point is free of the scene on both sides, and the checkers are deterministic
    from tgm.data.episodes import EpisodeStore

    store = EpisodeStore(tmp_path / "d")
    ep = store.load(store.entries()[0], frames=False)
    ck = scene_checkers(ep)
    for change in rem["via_points"]["per_episode"].get(store.entries()[0]["file"], {}).get("changes", []):
        if "via" in change:
            assert not ck.segment_collides(np.asarray(change["from"]), np.asarray(change["via"]))
            assert not ck.segment_collides(np.asarray(change["via"]), np.asarray(change["to"]))


def test_checkers_on_replay_reports_what_each_remedy_changed_and_its_seconds(tmp_path):
    from tgm.config import SimConfig
    from tgm.data.demos import generate_demos
    from tgm.data.replay.build import build_replay, replay_summary
    from tgm.sim.env import env_options

    generate_demos(["open_drawer"], 1, tmp_path / "d", seed=0, workers=1, image_size=16, progress=False)
    cfg = ReplayConfig(strategy="optimized", demo_aug_every=5, max_points=256)
    opts = env_options(SimConfig(ik_iterations=60))
    on = build_replay(tmp_path / "d", cfg, tmp_path / "on", sim_options=opts)
    off = build_replay(tmp_path / "d", cfg.model_copy(update={"checkers": "none"}), tmp_path / "off")
    s_on, s_off = replay_summary(on), replay_summary(off)
    remedies = {"motion_saliency", "ik_retreat", "via_points", "curvature_peaks", "clearance_offset"}
    assert set(s_on["cleaning"]) == remedies == set(s_off["cleaning"])
    for r in remedies:   # the summary reports the manifest's counts
        assert s_on["cleaning"][r]["num_changed"] == on["cleaning"]["remedies"][r]["num_changed"]
    # each remedy's seconds are part of the build's
    assert 0.0 < sum(s_on["cleaning"][r]["check_seconds"] for r in remedies) <= on["build_seconds"]
    # the checkers ran: IK probes and sweeps take time, the scenes were rebuilt with the sim section's options
    assert s_on["cleaning"]["ik_retreat"]["status"] == {"applied": 1}
    assert s_on["cleaning"]["via_points"]["status"] == {"applied": 1}
    assert s_on["cleaning"]["ik_retreat"]["check_seconds"] > 0.0 and s_on["checker_setup_seconds"] > 0.0
    assert on["inputs"]["checker_env_options"] == opts and s_on["checkers"] == "scene_checkers"
    # without them the two remedies are skipped and cost nothing; the identity of the two replays differs
    assert s_off["cleaning"]["ik_retreat"]["status"] == {"skipped: no checker": 1}
    assert s_off["cleaning"]["via_points"]["num_changed"] == 0 and s_off["checker_setup_seconds"] == 0.0
    assert on["content_hash"] != off["content_hash"]


def test_replay_stage_hashes_the_sim_section():
    from tgm.config import load_config
    from tgm.data.stage import REPLAY

    assert "sim" in REPLAY.sections
    a = load_config("smoke", "full").model_dump(mode="json")
    b = load_config("smoke", "full", ["sim.ik_iterations=50"]).model_dump(mode="json")
    assert REPLAY.key(a, {}) != REPLAY.key(b, {})
