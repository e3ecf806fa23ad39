import numpy as np
import pytest
import torch

from tgm.augment.mixup import (
    MixupPool,
    cross_task_mixup,
    intra_task_mixup,
    task_guided_mixup,
)
from tgm.augment.se3 import apply_se3, se3_augment
from tgm.config import MixupConfig
from tgm.core.bounds import SCENE_BOUNDS
from tgm.core.geometry import euler_to_quat, quat_angle, quat_to_matrix
from tgm.model.batch import collate, make_sample
from tgm.model.render import gaussian_heatmaps

torch.set_num_threads(1)


def _sample(rng, instruction, n, target, euler=(0.0, 0.0, 0.0), task="t", **extra):
    pts = rng.uniform(SCENE_BOUNDS[:3], SCENE_BOUNDS[3:], (n, 3)).astype(np.float32)
    pts[0] = target  # one point exactly at the target
    return make_sample(pts, rng.integers(0, 256, (n, 3)), instruction, [*target, *euler, 1, 0], task,
                       embedding=np.zeros(4, np.float32), **extra)


def test_se3_moves_points_and_target_together():
    rng = np.random.default_rng(0)
    s = _sample(rng, "a", 500, (0.1, 0.05, 0.1), euler=(0.2, -0.3, 0.4))
    for _ in range(20):
        out = se3_augment(s, rng)
        # the point that sat at the target still sits at the target
        assert np.allclose(out["points"][0], out["action"][:3], atol=1e-5)
        # distances are preserved (rigid), and the cloud did move
        d0 = np.linalg.norm(s["points"][1:50] - s["points"][0], axis=1)
        d1 = np.linalg.norm(out["points"][1:50] - out["points"][0], axis=1)
        assert np.allclose(d0, d1, atol=1e-4)
        assert np.all(out["action"][:3] >= np.array(SCENE_BOUNDS[:3]))
        assert np.all(out["action"][:3] <= np.array(SCENE_BOUNDS[3:]))
    assert not np.allclose(out["points"], s["points"])


def test_se3_rotates_the_orientation_by_the_same_yaw():
    rng = np.random.default_rng(1)
    s = _sample(rng, "a", 50, (0.1, 0.0, 0.2), euler=(0.3, 0.2, -0.5))
    yaw = np.deg2rad(30.0)
    out = apply_se3(s, yaw, (0.02, -0.01, 0.03))
    r0 = quat_to_matrix(euler_to_quat(s["action"][3:6]))
    r1 = quat_to_matrix(euler_to_quat(out["action"][3:6]))
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    assert np.allclose(r1, rz @ r0, atol=1e-5)
    # the gripper's approach axis turns with the scene: a vector fixed in the gripper frame rotates by rz
    assert quat_angle(euler_to_quat(out["action"][3:6]), euler_to_quat(s["action"][3:6])) == pytest.approx(
        yaw, abs=1e-5)
    assert out["action"][6] == s["action"][6] and out["action"][7] == s["action"][7]


def test_intra_task_mixup_concatenates_and_adds_targets():
    rng = np.random.default_rng(2)
    a, b = _sample(rng, "stack the cups", 100, (0.0, 0.1, 0.1)), _sample(rng, "stack the cups", 70, (0.3, -0.2, 0.05))
    m = intra_task_mixup(a, b)
    assert m["points"].shape == (170, 3) and m["rgb"].shape == (170, 3)
    assert np.array_equal(m["points"][:100], a["points"]) and np.array_equal(m["points"][100:], b["points"])
    assert m["instruction"] == a["instruction"] and np.array_equal(m["action"], a["action"])
    # Eq. 1: H~ = H1 + H2, renormalised per view
    batch = collate([m])
    h = gaussian_heatmaps(batch["target_points"], SCENE_BOUNDS, 32, mask=batch["target_mask"])
    h1 = gaussian_heatmaps(torch.tensor(a["action"][None, None, :3]), SCENE_BOUNDS, 32)
    h2 = gaussian_heatmaps(torch.tensor(b["action"][None, None, :3]), SCENE_BOUNDS, 32)
    assert torch.allclose(h, (h1 + h2) / 2, atol=1e-6)
    with pytest.raises(ValueError):
        intra_task_mixup(a, _sample(rng, "other", 10, (0, 0, 0.1)))


def test_cross_task_mixup_keeps_only_the_first_target():
    rng = np.random.default_rng(3)
    s = [_sample(rng, f"task {i}", 40 + i, (0.1 * i, 0.0, 0.1)) for i in range(3)]
    m = cross_task_mixup(s)
    assert m["points"].shape == (40 + 41 + 42, 3)
    assert m["instruction"] == "task 0" and np.array_equal(m["action"], s[0]["action"])
    batch = collate([m])
    assert batch["target_points"].shape == (1, 1, 3)  # Eq. 2: H~ = H1
    with pytest.raises(ValueError):
        cross_task_mixup([s[0], s[0]])


def test_task_guided_mixup_probabilities_and_pool():
    rng = np.random.default_rng(4)
    pool = MixupPool([_sample(rng, ins, 20, (0.0, 0.0, 0.1), task=ins) for ins in ["a", "a", "b", "c"]], rng)
    kinds = [pool.mix(0, MixupConfig(cross_task_prob=0.5, intra_task_prob=0.4)).get("mixup") for _ in range(2000)]
    frac_cross = sum("cross_task" in (k or "") for k in kinds) / len(kinds)
    frac_intra = sum("intra_task" in (k or "") for k in kinds) / len(kinds)
    assert frac_cross == pytest.approx(0.5, abs=0.04)
    assert frac_intra == pytest.approx(0.4, abs=0.04)          # drawn independently of cross-task
    assert kinds.count("intra_task+cross_task") / len(kinds) == pytest.approx(0.5 * 0.4, abs=0.03)
    # switching one off leaves the other's rate unchanged (w/o CTM / w/o ITM)
    for cfg, key, p in ((MixupConfig(cross_task=False, intra_task_prob=0.4), "intra_task", 0.4),
                        (MixupConfig(intra_task=False, cross_task_prob=0.5), "cross_task", 0.5)):
        ks = [pool.mix(0, cfg).get("mixup") for _ in range(2000)]
        assert set(ks) <= {None, key}
        assert ks.count(key) / len(ks) == pytest.approx(p, abs=0.04)
    off = MixupConfig(intra_task=False, cross_task=False)
    assert all(pool.mix(0, off).get("mixup") is None for _ in range(50))
    # sample 2 ("b") has no partner with the same instruction: intra-task is skipped, never self-mixed
    only_intra = MixupConfig(cross_task=False, intra_task_prob=1.0)
    assert pool.mix(2, only_intra).get("mixup") is None
    m = pool.mix(0, MixupConfig(cross_task_prob=1.0, cross_task_m=3))
    assert m["points"].shape[0] == 60 and m["instruction"] == "a"
    # both drawn: the same-goal partner first (two targets), then the distractors of other tasks (no targets)
    both = pool.mix(0, MixupConfig(intra_task_prob=1.0, cross_task_prob=1.0, cross_task_m=2))
    assert both["mixup"] == "intra_task+cross_task" and both["points"].shape[0] == 60
    assert both["instruction"] == "a" and both["extra_targets"].shape == (1, 3)
    assert collate([both])["target_points"].shape == (1, 2, 3)
    # the draw order: task_guided_mixup calls the partner functions only for the mixup it applies
    calls = []
    task_guided_mixup(pool.samples[0], np.random.default_rng(0), MixupConfig(cross_task_prob=0.0, intra_task_prob=0.0),
                      lambda i: calls.append("same"), lambda i, k: calls.append("other") or [])
    assert calls == []


def test_mixup_partners_respect_tasks_goals_and_steps():
    rng = np.random.default_rng(6)
    # task A: two paraphrases of variation 0 at steps 0 and 1, one sample of variation 1; task B: one sample
    spec = [("A", 0, "put it left", 0), ("A", 0, "place it on the left", 0), ("A", 0, "put it left", 1),
            ("A", 1, "put it right", 0), ("B", 0, "open it", 0)]
    samples = [_sample(rng, ins, 10, (0.0, 0.0, 0.1), task=t, variation=v, step=k) for t, v, ins, k in spec]
    pool = MixupPool(samples, rng)
    for _ in range(50):
        # intra-task: same task and variation (a paraphrase counts), the same step first; never itself
        p = pool.intra_partner(samples[0], exclude=0)
        assert p is samples[1]
        p = pool.intra_partner(samples[2], exclude=2)
        assert p["task"] == "A" and p["variation"] == 0 and p is not samples[2]
        # cross-task: only other tasks, never another variation or paraphrase of the same task
        assert [o["task"] for o in pool.cross_partners(samples[0], 3)] == ["B"]
    assert pool.intra_partner(samples[3], exclude=3) is None
    m = intra_task_mixup(samples[0], samples[1])        # paraphrases of one goal mix
    assert m["extra_targets"].shape == (1, 3)
    with pytest.raises(ValueError):
        intra_task_mixup(samples[0], samples[3])         # another variation does not
    single = MixupPool([s for s in samples if s["task"] == "A"], rng)
    assert single.mix(0, MixupConfig(cross_task_prob=1.0)).get("mixup") is None   # one task: no distractors


def test_augment_for_training_moves_every_target_with_the_scene():
    from tgm.augment.pipeline import augment_for_training
    from tgm.config import AugmentConfig

    rng = np.random.default_rng(5)
    samples = [_sample(rng, "a", 30, (0.0, 0.1, 0.1)), _sample(rng, "a", 30, (0.2, -0.1, 0.05))]
    pool = MixupPool(samples, rng)
    cfg = AugmentConfig(mixup={"cross_task": False, "intra_task_prob": 1.0})
    out = augment_for_training(pool, 0, cfg, rng)
    assert out["mixup"] == "intra_task" and out["points"].shape == (60, 3)
    # point 0 of each cloud sat on its target; after the shared SE(3) draw both still do
    assert np.allclose(out["points"][0], out["action"][:3], atol=1e-5)
    assert np.allclose(out["points"][30], out["extra_targets"][0], atol=1e-5)
    assert not np.allclose(out["points"][0], samples[0]["points"][0])


def test_start_pose_jitter_moves_only_the_robots_points_of_an_episodes_first_observation():
    from tgm.augment.start_pose import start_pose_jitter
    from tgm.sim.env import TgmEnv
    from tgm.sim.robot import rest_pose_boxes, rest_pose_mask

    boxes = rest_pose_boxes()
    env = TgmEnv("open_drawer", image_size=16)
    try:
        env.reset(seed=0)
        gripper = env.world.robot.grasp_pose()[0]           # at the rest pose: inside the hand's boxes
    finally:
        env.close()
    table = np.array([0.1, 0.1, 0.02])                       # on the table, outside every box
    assert rest_pose_mask(np.stack([gripper, table]), boxes).tolist() == [True, False]
    s = make_sample(np.stack([gripper, table]), np.zeros((2, 3)), "a", [*table, 0, 0, 0, 1, 0], "t", frame=0)
    rng = np.random.default_rng(0)
    moved = [start_pose_jitter(s, rng, 0.15, boxes) for _ in range(50)]
    d = np.stack([m["points"][0] - s["points"][0] for m in moved])
    assert np.all(np.abs(d[:, :2]) <= 0.15 + 1e-6) and np.abs(d[:, :2]).max() > 0.1 and np.all(d[:, 2] == 0)
    assert all(np.array_equal(m["points"][1], s["points"][1]) and np.array_equal(m["action"], s["action"])
               for m in moved)
    state = rng.bit_generator.state                          # later frames and the switch off: unchanged, no draw
    assert start_pose_jitter({**s, "frame": 3}, rng, 0.15, boxes)["points"] is s["points"]
    assert start_pose_jitter(s, rng, 0.0, boxes) is s and rng.bit_generator.state == state
