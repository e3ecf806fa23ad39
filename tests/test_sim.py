"""The simulated world: cameras and point-cloud geometry, determinism, perturbations, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.core.pointcloud import depth_to_points
from tgm.sim.cameras import CAMERA_NAMES
from tgm.sim.env import TgmEnv
from tgm.sim.expert import record_demo
from tgm.sim.perturb import SINGLE_FACTORS, UnknownPerturbationError
from tgm.sim.tasks import UnknownTaskError
from tgm.sim.world import World


@pytest.fixture(scope="module")
def box_world():
    w = World(image_size=128)
    w.reset()
    half = (0.05, 0.04, 0.03)
    center = np.array([0.08, -0.05, 0.03])
    w.add_box("probe", half, center, (1.0, 0.0, 0.0), mass=0.0)
    yield w, np.asarray(half), center
    w.close()


def _distance_to_box_surface(p, half, center):
    """Distance of points to the surface of an axis-aligned box."""
    q = np.abs(p - center) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0)
    return np.abs(outside + inside)


def test_four_named_cameras_with_intrinsics_and_extrinsics(box_world):
    w, _, _ = box_world
    obs = w.observe()
    assert obs["camera_names"] == list(CAMERA_NAMES)
    assert obs["rgb"].shape == (4, 128, 128, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (4, 128, 128)
    assert obs["intrinsics"].shape == (4, 3, 3) and obs["extrinsics"].shape == (4, 4, 4)
    # extrinsics are rigid transforms
    for e in obs["extrinsics"]:
        r = e[:3, :3]
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-4)


def test_point_cloud_surfaces_land_within_5mm_of_true_geometry(box_world):
    w, half, center = box_world
    obs = w.observe()
    checked = 0
    for c, name in enumerate(obs["camera_names"]):
        if name == "wrist":
            continue
        pts = depth_to_points(obs["depth"][c], obs["intrinsics"][c], obs["extrinsics"][c]).reshape(-1, 3)
        red = obs["rgb"][c].reshape(-1, 3)
        on_box = (red[:, 0] > 120) & (red[:, 1] < 60) & (red[:, 2] < 60)
        # keep pixels away from silhouette edges, where a pixel mixes box and background
        p = pts[on_box]
        assert len(p) > 30, f"{name} sees too little of the probe box"
        d = _distance_to_box_surface(p, half, center)
        assert np.percentile(d, 90) < 0.005, f"{name}: 90th percentile error {np.percentile(d, 90):.4f} m"
        checked += 1
        # the table top is z = 0
        table = (np.abs(pts[:, 2]) < 0.02) & ~on_box & (np.abs(pts[:, 0]) < 0.3) & (np.abs(pts[:, 1]) < 0.3)
        assert np.median(np.abs(pts[table, 2])) < 0.005
    assert checked == 3


def test_same_seed_gives_byte_identical_episode():
    env = TgmEnv("stack_blocks", image_size=32)
    a, _ = record_demo(env, 3)
    b, _ = record_demo(env, 3)
    env2 = TgmEnv("stack_blocks", image_size=32)
    c, _ = record_demo(env2, 3)
    for name in ("rgb", "depth", "gripper_pose", "joint_positions", "keyframes", "keyframe_actions"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert np.array_equal(getattr(a, name), getattr(c, name)), name
    assert a.instruction == c.instruction and a.success
    d, _ = record_demo(env, 4)
    assert not np.array_equal(a.gripper_pose[:5], d.gripper_pose[:5]) or a.instruction != d.instruction


@pytest.mark.parametrize("factor", [*SINGLE_FACTORS, "all_factors"])
def test_each_perturbation_visibly_changes_the_observation(factor):
    clean = TgmEnv("stack_blocks", image_size=64)
    pert = TgmEnv("stack_blocks", image_size=64, perturbation=factor)
    o1, i1 = clean.reset(seed=11)
    o2, i2 = pert.reset(seed=11)
    o1, o2 = clean.stack(o1), pert.stack(o2)
    assert i1["instruction"] == i2["instruction"] and i1["variation"] == i2["variation"]
    diff = np.abs(o1["rgb"][:3].astype(int) - o2["rgb"][:3].astype(int)).mean()
    assert diff > 0.2, f"{factor} changed the static cameras by only {diff:.3f} grey levels"
    clean.close(), pert.close()


def test_unknown_task_and_perturbation_list_the_valid_names():
    with pytest.raises(UnknownTaskError, match="valid tasks: .*stack_blocks"):
        TgmEnv("stack_blokcs")
    with pytest.raises(UnknownPerturbationError, match="valid: .*mo_color"):
        TgmEnv("stack_blocks", perturbation="mo_colour")


def test_step_before_reset_is_a_clear_error():
    env = TgmEnv("stack_blocks", image_size=32)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(8))


def test_env_step_executes_one_keyframe_action_and_reports_success():
    env = TgmEnv("stack_blocks", image_size=32)
    obs, info = env.reset(seed=5)
    assert not env.task.success(env.world)
    done = False
    for action in env.expert_actions():
        obs, reward, done, truncated, info = env.step(action, observe=False)
        assert not truncated
    assert done and reward == 1.0 and info["success"]
    assert env.n_actions <= 25


def test_unreachable_action_is_an_ik_failure_that_ends_the_episode():
    env = TgmEnv("stack_blocks", image_size=32)
    env.reset(seed=1)
    _, _, done, truncated, info = env.step(np.array([2.0, 0, 0.3, np.pi, 0, 0, 1, 0]), observe=False)
    assert done and not truncated and info["failure_cause"] == "ik_failure" and not info["success"]


def test_env_options_carry_the_sim_config_and_its_defaults_are_the_envs():
    from tgm.config import SimConfig
    from tgm.sim.env import env_options

    default = TgmEnv("stack_blocks", image_size=16)
    configured = TgmEnv("stack_blocks", **env_options(SimConfig(image_size=16)))
    try:
        for attr in ("image_size", "camera_names", "physics_hz", "control_hz", "steps_per_frame", "ik_iterations"):
            assert getattr(configured.world, attr) == getattr(default.world, attr), attr
        default.reset_state_only(0), configured.reset_state_only(0)
        assert configured.world.robot.ik_iterations == default.world.robot.ik_iterations
    finally:
        default.close(), configured.close()
    env = TgmEnv("stack_blocks", **env_options(SimConfig(image_size=16, cameras=["front", "wrist"], control_hz=10,
                                                         physics_hz=480, ik_iterations=7)))
    try:
        w = env.world
        assert w.camera_names == ["front", "wrist"] and w.steps_per_frame == 48 and w.control_hz == 10.0
        obs, _ = env.reset(seed=0)
        assert w.physics_hz == 480 and w.ik_iterations == 7 and w.robot.ik_iterations == 7
        obs = env.stack(obs)
        assert obs["camera_names"] == ["front", "wrist"] and obs["rgb"].shape == (2, 16, 16, 3)
    finally:
        env.close()


def test_the_low_poly_robot_names_meshes_of_this_install(tmp_path, monkeypatch):
    """The cached URDF holds absolute mesh paths: a copy made by another install (a deleted venv) is never reused."""
    import re
    from pathlib import Path

    from tgm.sim.robot import low_poly_urdf

    monkeypatch.setenv("TGM_CACHE", str(tmp_path))
    stale = tmp_path / "panda_lowpoly.urdf"            # the old fixed name, as another install left it
    stale.write_text('<robot><mesh filename="/gone/venv/link0.obj"/></robot>')
    text = Path(low_poly_urdf()).read_text()
    meshes = re.findall(r'filename="([^"]+)"', text)
    assert meshes and all(Path(m).is_file() for m in meshes)
