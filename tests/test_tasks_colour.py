"""The colour-named tasks: slide_block_to_color_target, push_buttons (order matters), stack_cups (black cups)."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.env import TgmEnv
from task_helpers import assert_expert_succeeds, assert_untouched_scene_fails, env_fixture

TASKS = ("slide_block_to_color_target", "push_buttons", "stack_cups")


env = env_fixture(TASKS, image_size=None)


@pytest.mark.parametrize("seed", [0, 1])
def test_expert_succeeds(env, seed):
    assert_expert_succeeds(env, [seed])


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 1, 2))


def test_instructions_and_variations(env):
    task = env.task
    assert task.n_variations >= 20
    for v in range(task.n_variations):
        ins = task.instructions(v)
        assert len(ins) >= 3 and len(set(ins)) == len(ins)


def test_push_buttons_order_matters():
    env = TgmEnv("push_buttons")
    try:
        task = env.task
        for seed in range(100):
            env.reset_state_only(seed)
            if len(task.order) >= 2:
                break
        assert len(task.order) >= 2
        task.order = list(reversed(task.order))      # the expert presses them in the wrong order
        for a in task.expert(env.world):
            env.world.execute(a)
        task.order = list(reversed(task.order))
        assert task.pressed and not task.success(env.world)
    finally:
        env.close()


def test_stack_cups_black_is_common():
    from tgm.sim.tasks import get_task
    from tgm.sim.world import World

    task = get_task("stack_cups")
    world = World(image_size=32)
    try:
        black = 0
        for v in range(task.n_variations):
            world.reset()
            task.build(world, np.random.default_rng(v), v)
            colors = [tuple(o.color) for o in (task.base, *task.cups)]
            black += (0.0, 0.0, 0.0) in colors
        assert black >= task.n_variations // 3
    finally:
        world.close()
