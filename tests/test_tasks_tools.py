"""The tool-use tasks: drag_stick (drag a cube onto the named target with a stick) and hockey (strike a puck into
the named goal with a stick whose blade passes a few millimetres above the table)."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from tgm.sim.env import TgmEnv
from task_helpers import assert_expert_succeeds, assert_laid_out, assert_same_episode, assert_untouched_scene_fails, env_fixture

TASKS = ("drag_stick", "hockey")


env = env_fixture(TASKS)


@pytest.mark.parametrize("seed", [0, 1000000])
def test_expert_succeeds(env, seed):
    assert_expert_succeeds(env, [seed])


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 1, 2))


def test_instructions_per_variation(env):
    task = env.task
    words = {"drag_stick": None, "hockey": ("left", "right")}[env.task_name]
    seen = set()
    for v in range(task.n_variations):
        ins = task.instructions(v)
        assert len(ins) >= 3 and len(set(ins)) == len(ins)
        assert not seen & set(ins), "two variations share an instruction"
        seen |= set(ins)
        if words is not None:
            assert all(words[v] in s for s in ins)
    if env.task_name == "drag_stick":
        from tgm.sim.colors import COLOR_NAMES

        assert task.n_variations == len(COLOR_NAMES)
        assert all(COLOR_NAMES[v] in s for v in range(task.n_variations) for s in task.instructions(v))


def test_factors_declared(env):
    from tgm.sim.perturb import FACTORS

    t = env.task
    assert set(t.unsupported_factors) <= set(FACTORS)
    assert all(isinstance(v, str) and v for v in t.unsupported_factors.values())
    env.reset_state_only(0)
    roles = {o.role for o in env.world.objects.values()}
    assert {"manipulated", "receiver"} <= roles
    assert env.task.targets == ["stick"]       # holding the cube / puck instead of the stick is a wrong object


def test_same_seed_gives_byte_identical_episode(env):
    assert_same_episode(env.task_name, 5)


@pytest.mark.parametrize("task", TASKS)
def test_layout_fits_extreme_sizes(task):
    from tgm.sim.perturb import PerturbationState
    from tgm.sim.tasks import get_task
    from tgm.sim.world import World

    t = get_task(task)
    world = World(image_size=16)
    try:
        for ms, rs in ((1.25, 1.25), (0.75, 1.25), (1.25, 0.75)):
            for seed in range(8):
                world.reset(PerturbationState("mo_size", seed, {"mo_size", "ro_size"},
                                              {"manipulated": ms, "receiver": rs}))
                t.build(world, np.random.default_rng(seed), seed % t.n_variations)
                assert_laid_out(world, f"{task} mo_size={ms} ro_size={rs} seed {seed}")
    finally:
        world.close()


def test_hockey_blade_passes_millimetres_above_the_table():
    """The stroke's lowest point: the blade's underside within a few millimetres of the table (the clearance
    case of Sec. III-A), and the puck is struck, not carried: it leaves the blade and slides into the goal."""
    env = TgmEnv("hockey", image_size=32)
    try:
        env.reset_state_only(3)
        w, task = env.world, env.task
        lows = []
        for k, action in enumerate(env.expert_actions()):
            if k == 3:
                assert action.ignore_collisions and action.position[2] < 0.03
                w.step_hooks.append(lambda _w: lows.append(pb.getAABB(task.stick.body, -1,
                                                                      physicsClientId=_w.c)[0][2]))
            w.execute(action)
            if k == 3:
                w.step_hooks.pop()
                # the blade stopped short of the mouth; the puck slid on, off the blade, into the goal
                assert task.success(w) and not w.contacts(task.stick.body, task.puck.body)
        assert task.success(w)
        low = min(lows)
        assert 0.0005 < low < 0.006, f"the stroke's lowest point is {low * 1000:.1f} mm above the table"
    finally:
        env.close()
