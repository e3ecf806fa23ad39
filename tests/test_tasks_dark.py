"""setup_chess and wipe_desk: the expert succeeds on fixed seeds, an untouched scene fails, the contract holds."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.env import TgmEnv
from task_helpers import assert_expert_succeeds, env_fixture

TASKS = ("setup_chess", "wipe_desk")
SEEDS = (0, 1)


env = env_fixture(TASKS, image_size=None)


@pytest.mark.parametrize("seed", SEEDS)
def test_expert_succeeds(env, seed):
    assert_expert_succeeds(env, [seed])


@pytest.mark.parametrize("seed", SEEDS)
def test_untouched_scene_fails(env, seed):
    env.reset_state_only(seed)
    env.world.settle(0.5)
    assert not env.task.success(env.world)


def test_instructions_and_roles(env):
    task = env.task
    for v in range(task.n_variations):
        ins = task.instructions(v)
        assert len(ins) >= 3 and len(set(ins)) == len(ins)
    env.reset_state_only(3)
    roles = {o.role for o in env.world.objects.values()}
    assert {"manipulated", "receiver"} <= roles


def test_expert_keyframes_are_few(env):
    env.reset_state_only(4)
    n = 0
    for action in env.expert_actions():
        env.world.execute(action)
        n += 1
    assert 3 <= n <= 8


def test_wipe_desk_zigzag_strokes_ignore_collisions():
    e = TgmEnv("wipe_desk")
    try:
        e.reset_state_only(5)
        acts = []
        for a in e.expert_actions():
            acts.append(a)
            e.world.execute(a)
        strokes = [a for a in acts if a.ignore_collisions]
        assert len(strokes) >= 3
        # the strokes alternate sides of the strip: the cross-strip offset changes sign at every vertex
        t = e.task
        v = [np.dot(np.asarray(a.position[:2]) - t.center, t.normal) for a in acts[1:1 + 5]]
        assert all(np.sign(v[i]) != np.sign(v[i + 1]) for i in range(len(v) - 1))
        assert e.task.success(e.world)
    finally:
        e.close()


def test_setup_chess_wrong_square_fails():
    import pybullet as pb

    e = TgmEnv("setup_chess")
    try:
        e.reset_state_only(0)
        t = e.task
        # a target piece put on the board but one square off its marker does not count
        for marker, name in zip(t.markers, t.targets):
            m, _ = e.world.pose(marker)
            p, q = e.world.pose(name)
            off = 2.2 * t.sq_half * np.array([np.cos(t.board_yaw), np.sin(t.board_yaw)])
            pb.resetBasePositionAndOrientation(e.world.objects[name].body,
                                               (m[0] + off[0], m[1] + off[1], p[2] + t.board_top + 0.002),
                                               q, physicsClientId=e.world.c)
        e.world.settle(0.3)
        assert not t.success(e.world)
    finally:
        e.close()
