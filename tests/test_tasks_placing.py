"""The placing tasks: place_wine_at_rack_location (the named slot of a wine rack) and put_groceries_in_cupboard
(the named grocery into an open wall cupboard)."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.env import TgmEnv
from tgm.sim.expert import check_expert
from task_helpers import assert_expert_succeeds, assert_laid_out, assert_same_episode, assert_untouched_scene_fails, env_fixture

TASKS = ("place_wine_at_rack_location", "put_groceries_in_cupboard")


env = env_fixture(TASKS)


@pytest.mark.parametrize("seed", [0, 1])
def test_expert_succeeds(env, seed):
    assert_expert_succeeds(env, [seed])


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 1, 2))


@pytest.mark.parametrize("task", TASKS)
def test_expert_under_all_factors(task):
    e = TgmEnv(task, image_size=32, perturbation="all_factors")
    try:
        ok, cause = check_expert(e, 3)
        assert ok, f"{task}/all_factors seed 3: {cause}"
    finally:
        e.close()


@pytest.mark.parametrize("task", TASKS)
def test_layout_fits_extreme_sizes(task):
    """The scene lays out at the extremes of MO-SIZE and RO-SIZE (small items before a large receiver and the
    reverse), for every variation."""
    from tgm.sim.perturb import PerturbationState
    from tgm.sim.tasks import get_task
    from tgm.sim.world import World

    t = get_task(task)
    world = World(image_size=16)
    try:
        for ms, rs in ((1.25, 1.25), (0.75, 1.25), (1.25, 0.75)):
            for seed in range(6):
                world.reset(PerturbationState("mo_size", seed, {"mo_size", "ro_size"},
                                              {"manipulated": ms, "receiver": rs}))
                t.build(world, np.random.default_rng(seed), seed % t.n_variations)
                assert_laid_out(world, f"{task} mo_size={ms} ro_size={rs} seed {seed}")
    finally:
        world.close()


def test_instructions_and_variations(env):
    task = env.task
    assert task.n_variations >= 3
    seen = set()
    for v in range(task.n_variations):
        ins = task.instructions(v)
        assert len(ins) >= 3 and len(set(ins)) == len(ins)
        assert not seen & set(ins), f"variation {v} shares an instruction with another variation"
        seen |= set(ins)


def test_factors_declared(env):
    from tgm.sim.perturb import FACTORS

    task = env.task
    assert set(task.unsupported_factors) <= set(FACTORS)
    assert all(isinstance(r, str) and r for r in task.unsupported_factors.values())
    env.reset_state_only(0)
    roles = {o.role for o in env.world.objects.values()}
    assert {"manipulated", "receiver"} <= roles


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_gives_byte_identical_episode(task):
    assert_same_episode(task, 3)


def test_wine_in_the_named_slot_only():
    env = TgmEnv("place_wine_at_rack_location", image_size=32)
    try:
        ok, cause = check_expert(env, 4)
        assert ok, cause
        task = env.task
        others = [s for s in ("left", "middle", "right") if s != task.slot]
        assert task.in_slot(env.world, task.slot) and not any(task.in_slot(env.world, s) for s in others)
    finally:
        env.close()


def test_groceries_other_items_stay_out():
    env = TgmEnv("put_groceries_in_cupboard", image_size=32)
    try:
        ok, cause = check_expert(env, 2)
        assert ok, cause
        task = env.task
        assert len(task.items) == 3 and task.target in task.items
        assert [n for n in task.items if task.in_cupboard(env.world, n)] == [task.target]
    finally:
        env.close()
