"""Scripted expert demonstrations: run a task's oracle in the environment and record an Episode.

The full frame stream is recorded at the world's control rate; after each keyframe action completes, one more
frame is recorded and its index is the keyframe's annotation. The per-frame ignore-collisions flag is that of
the motion leading to the next keyframe (``tgm.core.types.Episode.ignore_collisions``).
"""

from __future__ import annotations

import time

import numpy as np

from tgm.core.io import jsonable
from tgm.core.types import Episode
from tgm.sim.env import TgmEnv

FRAME_KEYS = ("rgb", "depth", "extrinsics", "gripper_pose", "gripper_open", "joint_positions",
              "joint_velocities", "semantic")


def record_demo(env: TgmEnv, seed: int, max_keyframes: int = 25, named: int = 0) -> tuple[Episode, dict]:
    """Run the expert for ``seed`` (its scene with candidate ``named`` named: ``TgmEnv.reset``); returns the
    episode (``success`` says whether to keep it) and stats."""
    t0 = time.perf_counter()
    _, info = env.reset(seed=int(seed), options={"named": named} if named else None)
    world = env.world
    obs = world.observe(semantic=True)
    frames = [obs]
    world.recorder = lambda: frames.append(world.observe(semantic=True))
    keyframes, actions, failure = [], [], None
    scene_colors = world.scene_colors()
    try:
        for action in env.expert_actions():
            if len(actions) >= max_keyframes:
                failure = "too_many_keyframes"
                break
            result = world.execute(action)
            actions.append(action.to_array())
            if result.ik_failed:
                failure = "ik_failure"
                break
            world.recorder = None
            frames.append(world.observe(semantic=True))
            world.recorder = lambda: frames.append(world.observe(semantic=True))
            keyframes.append(len(frames) - 1)
    finally:
        world.recorder = None
    success = failure is None and bool(env.task.success(world))
    if failure is None and not success:
        failure = "success_check_failed"
    acts = np.array(actions, np.float32).reshape(-1, 8)
    kf = np.array(keyframes, np.int32)
    T = len(frames)
    ignore = np.zeros(T, np.uint8)
    if len(kf):
        nxt = np.searchsorted(kf, np.arange(T), side="right")   # index of the next keyframe after frame t
        valid = nxt < len(kf)
        ignore[valid] = acts[np.minimum(nxt, len(kf) - 1), 7][valid].astype(np.uint8)
    stack = {k: np.stack([f[k] for f in frames]) for k in FRAME_KEYS}
    ep = Episode(
        task=env.task_name, variation=info["variation"], instruction=info["instruction"], seed=int(seed),
        success=success, camera_names=list(obs["camera_names"]),
        rgb=stack["rgb"].astype(np.uint8), depth=stack["depth"].astype(np.float16),
        intrinsics=obs["intrinsics"].astype(np.float32), extrinsics=stack["extrinsics"].astype(np.float32),
        gripper_pose=stack["gripper_pose"].astype(np.float32),
        gripper_open=stack["gripper_open"].astype(np.float32),
        joint_positions=stack["joint_positions"].astype(np.float32),
        joint_velocities=stack["joint_velocities"].astype(np.float32), ignore_collisions=ignore,
        semantic=stack["semantic"].astype(np.uint8),
        keyframes=kf, keyframe_actions=acts[: len(kf)], perturbation=env.perturbation,
        instructions=list(info["instructions"]), control_hz=float(world.control_hz),
        meta={"failure": failure, "perturbation_log": jsonable(getattr(world.perturbation, "log", {})),
              "scene_colors": scene_colors, **({"named": int(named)} if named else {})},
    )
    stats = {"seconds": time.perf_counter() - t0, "frames": T, "keyframes": len(kf), "failure": failure}
    return ep, stats


def check_expert(env: TgmEnv, seed: int, max_keyframes: int = 25) -> tuple[bool, str | None]:
    """Run the expert without rendering (for success sweeps): (success, failure cause)."""
    env.world.recorder = None
    env.reset_state_only(seed)
    n = 0
    for action in env.expert_actions():
        n += 1
        if n > max_keyframes:
            return False, "too_many_keyframes"
        if env.world.execute(action).ik_failed:
            return False, "ik_failure"
    ok = bool(env.task.success(env.world))
    return ok, None if ok else "success_check_failed"
