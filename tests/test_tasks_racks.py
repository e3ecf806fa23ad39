"""The rack tasks: place_cups (hang cups on the mug tree) and empty_dishwasher (a plate out of the dish rack)."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.env import TgmEnv, seed_variation
from tgm.sim.expert import check_expert
from task_helpers import assert_expert_succeeds, assert_same_episode, assert_untouched_scene_fails, env_fixture

TASKS = ("place_cups", "empty_dishwasher")
# place_cups is long with three cups (15 keyframes): seeds whose variation asks for one cup here, and two (seed
# 6, run twice) in the determinism test below
SEEDS = {"place_cups": (11,), "empty_dishwasher": (0, 1)}


env = env_fixture(TASKS)


def test_seeds_cover_the_intended_variations():
    assert [seed_variation("place_cups", s) for s in (*SEEDS["place_cups"], 6)] == [0, 1]
    assert [seed_variation("empty_dishwasher", s) for s in SEEDS["empty_dishwasher"]] == [2, 1]


def test_expert_succeeds(env):
    assert_expert_succeeds(env, SEEDS[env.task_name])


# MO-SIZE seeds with small and large objects: a small plate grasped low beside the basket's end wire, a large one
# wider than a nominal basket; a small cup whose hand would hang against the tree's pole
SIZE_SEEDS = {"place_cups": (0,), "empty_dishwasher": (4, 5)}


@pytest.mark.parametrize("task", TASKS)
def test_expert_succeeds_with_small_and_large_objects(task):
    env = TgmEnv(task, image_size=32, perturbation="mo_size")
    try:
        scales = []
        for seed in SIZE_SEEDS[task]:
            ok, cause = check_expert(env, seed)
            assert ok, f"{task}/mo_size seed {seed}: {cause}"
            scales.append(env.task.ms if task == "place_cups" else env.task.target.scale)
        assert min(scales) < 0.85 and (task == "place_cups" or max(scales) > 1.15), scales
    finally:
        env.close()


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 3))


def test_instructions_per_variation(env):
    task = env.task
    assert task.n_variations == 3
    seen = set()
    for v in range(task.n_variations):
        ins = task.instructions(v)
        assert len(ins) >= 4 and len(set(ins)) == len(ins)
        assert not seen & set(ins), "two variations share an instruction"
        seen |= set(ins)


def test_unsupported_factors_are_declared_and_roles_are_set(env):
    from tgm.sim.perturb import FACTORS

    task = env.task
    assert set(task.unsupported_factors) <= set(FACTORS)
    env.reset_state_only(0)
    roles = {o.role for o in env.world.objects.values()}
    assert {"manipulated", "receiver"} <= roles


def test_same_seed_gives_byte_identical_episode():
    assert_same_episode("empty_dishwasher", 9)


def test_place_cups_is_deterministic_and_one_cup_is_not_two():
    """Two runs of the same seed hang the cups at identical poses; on a seed asking for two cups, the scene after
    the first cup (five keyframes) is not a success, and after the second it is."""
    env = TgmEnv("place_cups", image_size=32)
    try:
        poses = []
        for _ in range(2):
            env.reset_state_only(6)
            task, world = env.task, env.world
            assert task.n_target == 2
            for k, a in enumerate(task.expert(world)):
                world.execute(a)
                if k == 4:
                    assert len(task.hanging(world)) == 1 and not task.success(world)
            assert task.success(world)
            poses.append(np.concatenate([np.concatenate(world.pose(c.name)) for c in task.cups]))
        assert np.array_equal(poses[0], poses[1])
    finally:
        env.close()
