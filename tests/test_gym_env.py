"""tgm.sim.TgmEnv is a gymnasium environment: gymnasium's own checker passes for every registered task, the
registry builds it with keyword arguments, wrappers wrap it, and an IK failure ends an episode as a failure."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import tgm.sim  # noqa: F401 - registers the tasks
from tgm.sim.env import TgmEnv
from tgm.sim.registration import env_id, register_envs
from tgm.sim.tasks import TASK_NAMES

pytestmark = pytest.mark.integration
SMALL = {"image_size": 32}


def test_every_task_is_registered_under_its_camel_case_id():
    ids = register_envs()
    assert env_id("stack_cups") == "tgm/StackCups-v0"
    assert env_id("slide_block_to_color_target") == "tgm/SlideBlockToColorTarget-v0"
    assert set(ids) == {env_id(t) for t in TASK_NAMES} and set(ids) <= set(gym.registry)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_gymnasium_check_env_passes(task):
    env = gym.make(env_id(task), render_mode="rgb_array", **SMALL)
    try:
        check_env(env.unwrapped)        # spaces, reset seeding and options, step determinism, render, close
    finally:
        env.close()


def test_make_passes_keyword_arguments_and_reset_follows_the_api():
    env = gym.make("tgm/StackCups-v0", perturbation="distractor", render_mode="rgb_array", **SMALL)
    base = env.unwrapped
    assert isinstance(base, TgmEnv) and base.perturbation == "distractor"
    obs, info = env.reset(seed=7)
    assert env.observation_space.contains(obs)
    assert obs["front_rgb"].shape == (32, 32, 3) and obs["wrist_depth"].shape == (32, 32)
    assert obs["intrinsics"].shape == (4, 3, 3) and obs["extrinsics"].shape == (4, 4, 4)
    assert obs["instruction"] == info["instruction"] and info["seed"] == 7
    again, _ = env.reset(seed=7)
    assert np.array_equal(again["front_rgb"], obs["front_rgb"])   # an episode is a pure function of its seed
    frame = env.render()
    assert frame.shape == (32, 32, 3) and frame.dtype == np.uint8
    stacked = base.stack(obs)
    assert stacked["rgb"].shape == (4, 32, 32, 3) and stacked["camera_names"] == list(base.world.camera_names)
    env.close()


def test_an_unreachable_pose_terminates_the_episode_as_a_failure():
    env = gym.make("tgm/StackCups-v0", **SMALL)
    env.reset(seed=0)
    far = np.array([2.0, 2.0, 2.0, np.pi, 0.0, 0.0, 1.0, 0.0], np.float32)   # outside the workspace
    obs, reward, terminated, truncated, info = env.step(far)
    assert terminated and not truncated and reward == 0.0
    assert info["failure_cause"] == "ik_failure" and info["success"] is False
    env.close()


def test_wrappers_and_running_out_of_actions_truncate():
    env = gym.wrappers.TimeLimit(gym.make("tgm/OpenDrawer-v0", **SMALL), max_episode_steps=1)
    _, info = env.reset(seed=3)
    home = env.unwrapped.world.robot.grasp_pose()
    stay = np.array([*home[0], np.pi, 0.0, 0.0, 1.0, 0.0], np.float32)
    _, _, terminated, truncated, _ = env.step(stay)
    assert truncated and not terminated
    env.close()


def _opencv_points(depth, k, cam_to_world):
    """Textbook OpenCV back-projection (no project code): x = (u - cx) z / fx, y = (v - cy) z / fy."""
    h, w = depth.shape
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = depth.astype(np.float64)
    cam = np.stack([(uu - k[0, 2]) * z / k[0, 0], (vv - k[1, 2]) * z / k[1, 1], z], -1).reshape(-1, 3)
    return cam @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def _on_a_body(env, pts, tol=0.004):
    """Whether each point lies in the axis-aligned box PyBullet reports for some body or link (tol m)."""
    import pybullet as pb

    c = env.world.c
    boxes = []
    for b in range(pb.getNumBodies(physicsClientId=c)):
        body = pb.getBodyUniqueId(b, physicsClientId=c)
        if body == env.world.table:
            continue
        for link in range(-1, pb.getNumJoints(body, physicsClientId=c)):
            lo, hi = pb.getAABB(body, link, physicsClientId=c)
            boxes.append((np.asarray(lo) - tol, np.asarray(hi) + tol))
    inside = np.zeros(len(pts), bool)
    for lo, hi in boxes:
        inside |= np.all((pts >= lo) & (pts <= hi), axis=1)
    return inside


@pytest.mark.parametrize("task", ["stack_cups", "open_drawer", "close_jar"])
def test_recorded_intrinsics_are_exact_opencv_intrinsics(task):
    env = gym.make(env_id(task), image_size=128).unwrapped
    obs, _ = env.reset(seed=1)
    for c, cam in enumerate(env.world.camera_names):
        if cam == "wrist":
            continue
        k, e = obs["intrinsics"][c], obs["extrinsics"][c]
        pts = _opencv_points(obs[f"{cam}_depth"], k, e)
        above = pts[(pts[:, 2] > 0.01) & (np.abs(pts[:, 0]) < 0.6) & (np.abs(pts[:, 1]) < 0.6)]
        on = _on_a_body(env, above).mean()
        assert on > 0.97, f"{task}/{cam}: {100 * (1 - on):.1f}% of above-table points off every body"
        # the same depth with the principal point at the image centre (the renderer's offset left out) misses
        shifted = k.copy()
        shifted[0, 2], shifted[1, 2] = 64.0, 64.0
        pts = _opencv_points(obs[f"{cam}_depth"], shifted, e)
        above = pts[(pts[:, 2] > 0.01) & (np.abs(pts[:, 0]) < 0.6) & (np.abs(pts[:, 1]) < 0.6)]
        assert _on_a_body(env, above).mean() < on
    env.close()


def test_the_observation_carries_each_cameras_robot_mask():
    """``<camera>_robot`` is 1 on the robot's pixels (PyBullet's segmentation), the label bit demos record."""
    from tgm.core.types import MASK_ROBOT

    env = TgmEnv("open_drawer", image_size=32)
    try:
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        stacked = env.stack(obs)
        assert stacked["robot"].shape == stacked["depth"].shape and stacked["robot"].dtype == np.uint8
        assert stacked["robot"][env.world.camera_names.index("wrist")].sum() > 0      # the fingers in view
        assert 0 < stacked["robot"].mean() < 0.5
        sem = env.world.observe(semantic=True)["semantic"]
        np.testing.assert_array_equal((sem & MASK_ROBOT) > 0, stacked["robot"] > 0)
    finally:
        env.close()


def test_a_semantic_env_carries_the_named_objects_mask_to_the_policys_cloud():
    """``env.semantic`` (the oracle-grounding diagnostic): observations also hold ``<camera>_semantic``, and the
    policy's cloud takes its label bits from it, the named cup's points marked ``MASK_NAMED``; off by default."""
    from tgm.core.pointcloud import stacked_cloud
    from tgm.core.types import MASK_NAMED, MASK_ROBOT

    env = TgmEnv("stack_cups", image_size=32)
    try:
        obs, _ = env.reset(seed=0)
        assert "front_semantic" not in obs and "semantic" not in env.stack(obs)
        env.semantic = True
        obs, _ = env.reset(seed=0)
        stacked = env.stack(obs)
        np.testing.assert_array_equal((stacked["semantic"] & MASK_ROBOT) > 0, stacked["robot"] > 0)
        _, _, labels = stacked_cloud(stacked, 4096, np.random.default_rng(0))
        assert 0 < ((labels & MASK_NAMED) > 0).mean() < 0.2 and ((labels & MASK_ROBOT) > 0).any()
    finally:
        env.close()
