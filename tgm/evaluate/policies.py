"""Policies the evaluator can run: the protocol, the oracle, the random baseline, and ``load_policy``.

A policy maps an observation (the env's observation dict) and the instruction to one 8D keyframe ``Action``.
``reset(env_info)`` is called at the start of every episode with the env's ``info()`` dict plus ``env`` (the
live ``TgmEnv``; only the oracle may look at it) and ``seed``.

``needs_observation`` tells the rollout whether it must render cameras before each ``act``: the oracle reads the
simulator, not the pixels, so it can be evaluated with rendering off (a real policy always gets rendered
observations). Without rendering, ``act`` receives a proprioceptive observation (gripper pose, gripper open,
joint positions, instruction) and no images.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from tgm.core.action import Action


@runtime_checkable
class Policy(Protocol):
    needs_observation: bool

    def reset(self, env_info: dict) -> None: ...

    def act(self, observation: dict, instruction: str) -> Action: ...


class PolicyLoadError(RuntimeError):
    """The policy spec cannot be turned into a policy (phrased for the person who typed it)."""


def hold_action(observation: dict | None, env=None) -> Action:
    """An action that keeps the gripper where it is (used when a policy has nothing left to do)."""
    from tgm.core.geometry import quat_to_euler

    if observation is not None and "gripper_pose" in observation:
        pose = np.asarray(observation["gripper_pose"], float)
        open_ = bool(observation.get("gripper_open", 1.0) > 0.5)
    else:
        p, q = env.world.robot.grasp_pose()
        pose = np.concatenate([p, q])
        open_ = bool(env.world.robot.is_open)
    return Action(tuple(float(v) for v in pose[:3]), quat_to_euler(pose[3:7]), open_, True)


class OraclePolicy:
    """Replays the scripted expert's keyframes for the episode's seed.

    The expert is a generator that reads the scene between keyframes, so the oracle pulls one action per
    ``act`` call from ``env.expert_actions()`` (the rollout executes each before asking for the next). When the
    expert is exhausted before the task's check passes, the oracle holds its pose until the action limit.
    """

    needs_observation = False
    name = "oracle"

    def __init__(self):
        self._actions = None
        self._env = None

    def reset(self, env_info: dict) -> None:
        env = env_info.get("env")
        if env is None:
            raise ValueError("OraclePolicy.reset needs env_info['env'] (the live TgmEnv)")
        self._env = env
        self._actions = iter(env.expert_actions())

    def act(self, observation: dict, instruction: str) -> Action:
        if self._actions is None:
            raise RuntimeError("call reset(env_info) before act()")
        try:
            return next(self._actions)
        except StopIteration:
            self._actions = iter(())
            return hold_action(observation, self._env)


class RandomPolicy:
    """Uniformly random keyframes: positions in the tabletop workspace (objects live in x [-0.15, 0.3],
    y [-0.3, 0.3]; heights up to 0.3 m), a random yaw of a top-down gripper (or a uniformly random
    orientation), a random gripper state; collisions are not ignored. With ``reachable_only`` (default) a pose
    is re-drawn (up to 50 times) until IK reaches it, so episodes run on to the action limit instead of ending
    at the first unreachable pose. Seeded per (task, seed): reproducible, and different across tasks."""

    needs_observation = False
    name = "random"
    LOW = (-0.15, -0.3, 0.0)
    HIGH = (0.3, 0.3, 0.3)

    def __init__(self, seed: int = 0, orientation: str = "down", reachable_only: bool = True):
        if orientation not in ("down", "uniform"):
            raise ValueError("orientation must be 'down' or 'uniform'")
        self.base_seed = seed
        self.orientation = orientation
        self.reachable_only = reachable_only
        self.rng = np.random.default_rng(seed)
        self._env = None

    def reset(self, env_info: dict) -> None:
        import zlib

        task = zlib.crc32(str(env_info.get("task", "")).encode())
        self.rng = np.random.default_rng([self.base_seed, task, int(env_info.get("seed") or 0)])
        self._env = env_info.get("env")

    def _draw(self):
        from tgm.core.geometry import down_quat, euler_to_quat, quat_to_euler

        pos = self.rng.uniform(self.LOW, self.HIGH)
        if self.orientation == "down":
            euler = quat_to_euler(down_quat(float(self.rng.uniform(-np.pi, np.pi))))
        else:
            q = self.rng.normal(size=4)
            euler = quat_to_euler(q / np.linalg.norm(q))
        return pos, euler, euler_to_quat(euler)

    def act(self, observation: dict, instruction: str) -> Action:
        pos, euler, quat = self._draw()
        if self.reachable_only and self._env is not None:
            for _ in range(50):
                if self._env.world.reachable(pos, quat):
                    break
                pos, euler, quat = self._draw()
        return Action(tuple(float(v) for v in pos), tuple(float(v) for v in euler), bool(self.rng.random() < 0.5),
                      False)


def load_policy(spec, **kwargs) -> Policy:
    """``spec``: 'oracle' | 'random' | a checkpoint directory | 'package.module:factory' | a Policy object.

    A checkpoint directory is loaded by ``tgm.model.policy.load_checkpoint_policy(path)`` (imported lazily, so
    the evaluator does not import torch for the oracle). ``module:factory`` calls ``factory(**kwargs)`` (used
    for plug-in and fault-injection policies; it must be importable in worker processes too).
    """
    if not isinstance(spec, (str, Path)):
        if isinstance(spec, Policy) or (hasattr(spec, "act") and hasattr(spec, "reset")):
            return spec
        raise PolicyLoadError(f"not a policy spec: {spec!r}")
    text = str(spec)
    if text == "oracle":
        return OraclePolicy()
    if text == "random":
        return RandomPolicy(**kwargs)
    path = Path(text).expanduser()
    if path.is_dir():
        from tgm.model.policy import load_checkpoint_policy   # here: the oracle's evaluator never imports torch

        try:
            return load_checkpoint_policy(path)
        except (OSError, ValueError, KeyError) as e:   # an empty, truncated or corrupt folder: name it
            raise PolicyLoadError(f"cannot load the policy in {path}: {e}") from None
    if ":" in text and not path.exists():
        mod_name, _, attr = text.partition(":")
        try:
            factory = getattr(importlib.import_module(mod_name), attr)
        except (ImportError, AttributeError) as e:
            raise PolicyLoadError(f"cannot import policy factory {text!r}: {e}") from e
        return factory(**kwargs)
    if path.exists():
        raise PolicyLoadError(f"policy {text!r} is a file; a checkpoint is a directory")
    raise PolicyLoadError(f"unknown policy {text!r}: expected 'oracle', 'random', a checkpoint directory, "
                          "or 'module:factory'")


def policy_needs_observation(policy) -> bool:
    return bool(getattr(policy, "needs_observation", True))
