"""What every task's tests check in the same way: one env per task, the expert succeeds, an untouched scene fails,
and the same seed records a byte-identical episode."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.env import TgmEnv
from tgm.sim.expert import check_expert, record_demo

EPISODE_FIELDS = ("rgb", "depth", "gripper_pose", "joint_positions", "keyframes", "keyframe_actions")


def env_fixture(tasks, image_size: int | None = 32):
    """A module-scoped ``env`` fixture over ``tasks`` (``env = env_fixture(TASKS)`` in a test module)."""
    @pytest.fixture(scope="module", params=tasks)
    def env(request):
        e = TgmEnv(request.param) if image_size is None else TgmEnv(request.param, image_size=image_size)
        yield e
        e.close()
    return env


def assert_expert_succeeds(env, seeds) -> None:
    for seed in seeds:
        ok, cause = check_expert(env, seed)
        assert ok, f"{env.task_name} seed {seed}: {cause}"


def assert_untouched_scene_fails(env, seeds, settle_s: float | None = 0.5) -> None:
    for seed in seeds:
        env.reset_state_only(seed)
        if settle_s:
            env.world.settle(settle_s)
        assert not env.task.success(env.world), f"{env.task_name} seed {seed} succeeds without acting"


def assert_same_episode(task: str, seed: int, first=None) -> None:
    """The same seed twice in one env and once in a fresh one: byte-identical episodes (``first``: one recorded
    already)."""
    env, other = TgmEnv(task, image_size=32), TgmEnv(task, image_size=32)
    try:
        a = first if first is not None else record_demo(env, seed)[0]
        b, c = record_demo(env, seed)[0], record_demo(other, seed)[0]
        assert a.success
        for name in EPISODE_FIELDS:
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
            assert np.array_equal(getattr(a, name), getattr(c, name)), name
        assert a.instruction == b.instruction == c.instruction
    finally:
        env.close(), other.close()
