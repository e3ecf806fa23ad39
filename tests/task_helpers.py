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


def assert_laid_out(world, task: str, penetration_m: float = 0.003) -> None:
    """The scene ``task`` built fits: every object lies inside the scene bounds, and no two objects overlap by
    more than ``penetration_m`` (the depth PyBullet reports between their collision shapes)."""
    import pybullet as pb

    from tgm.core.bounds import SCENE_BOUNDS

    objs = list(world.objects.values())
    for o in objs:
        lo, hi = pb.getAABB(o.body, physicsClientId=world.c)
        assert SCENE_BOUNDS[0] <= lo[0] and hi[0] <= SCENE_BOUNDS[3] and SCENE_BOUNDS[1] <= lo[1] \
            and hi[1] <= SCENE_BOUNDS[4], f"{task}: {o.name} outside the scene bounds ({lo}, {hi})"
    pb.performCollisionDetection(physicsClientId=world.c)
    for i, a in enumerate(objs):
        for b in objs[i + 1:]:
            deepest = min((c[8] for c in pb.getClosestPoints(a.body, b.body, 0.0, physicsClientId=world.c)),
                          default=0.0)
            assert deepest >= -penetration_m, f"{task}: {a.name} and {b.name} overlap by {-deepest * 1000:.1f} mm"
