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
    # straight through a block at its height: collides; the same line 30 cm up: free
    a, b = bp + [-0.2, 0.0, 0.0], bp + [0.2, 0.0, 0.0]
    assert sc.segment_collides(a, b)
    assert "block_0" in sc.obstacles(a, b)
    assert not sc.segment_collides(a + [0, 0, 0.3], b + [0, 0, 0.3])
    # ending on the block (a grasp) is not a collision with it; skimming the table top is not either
    far = bp + [0.0, 0.0, 0.25]
    assert "block_0" not in sc.obstacles(far, bp)
    plate, _ = w.pose("target_plate")
    assert not sc.obstacles(plate + [-0.03, 0.0, 0.012], plate + [0.03, 0.0, 0.012])   # plate top at 0.004
    # the carried block is no obstacle: the gripper closes on block_0 at frame 5
    sc2 = SceneChecker(_fake_episode(grasp=bp))
    assert [t[:3] for t in sc2._timeline] == [(5, None, block.body)]
    assert sc2.state_at(2) is None and sc2.state_at(10) == block.body
    hit = sc.obstacles(a, b)
    assert sc2.segment_collides(a, b, carried=None)
    if hit == ["block_0"]:
        assert not sc2.segment_collides(a, b, carried=block.body)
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
    m2 = build(tmp_path / "d", cfg.model_copy(update={"checkers": "sim"}), tmp_path / "r2")
    assert m2["cleaning"]["remedies"]["via_points"] == rem["via_points"]          # config default, same result
    m3 = build(tmp_path / "d", cfg, tmp_path / "r3")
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
