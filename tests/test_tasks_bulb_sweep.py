"""light_bulb_in and sweep_to_dustpan_of_size: the expert succeeds, an untouched scene fails, the instructions
name the variation, both tasks name manipulated and receiver objects (which the size factors scale), the wrong
bulb / an unscrewed bulb / the wrong dustpan fail, the expert's keyframes are the RLBench heuristic's, and episodes
are deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.core.action import Action
from tgm.data.keyframes import discover_episode_keyframes, keyframe_agreement
from tgm.sim.env import TgmEnv
from tgm.sim.expert import record_demo
from tgm.sim.perturb import FACTORS
from tgm.sim.tasks import TASK_NAMES, get_task
from task_helpers import assert_expert_succeeds, assert_same_episode, assert_untouched_scene_fails, env_fixture

TASKS = ("light_bulb_in", "sweep_to_dustpan_of_size")


env = env_fixture(TASKS)


def test_registered():
    assert set(TASKS) <= set(TASK_NAMES)


@pytest.mark.parametrize("seed", [0, 1])
def test_expert_succeeds(env, seed):
    assert_expert_succeeds(env, [seed])


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 1, 2))


def test_instructions_name_the_variation():
    from tgm.sim.colors import COLOR_NAMES

    bulb = get_task("light_bulb_in")
    assert bulb.n_variations == len(COLOR_NAMES)
    sweep = get_task("sweep_to_dustpan_of_size")
    assert sweep.n_variations == 2
    for task, names in ((bulb, COLOR_NAMES), (sweep, ("tall", "short"))):
        for v in range(task.n_variations):
            ins = task.instructions(v)
            assert len(ins) >= 3 and len(set(ins)) == len(ins)
            assert all(names[v] in s for s in ins)
        assert set(task.unsupported_factors) <= set(FACTORS)


def _run(env, actions):
    for a in actions:
        env.world.execute(a)


def test_wrong_bulb_and_unscrewed_bulb_fail():
    env = TgmEnv("light_bulb_in", image_size=32)
    try:
        task = env.task
        env.reset_state_only(0)
        task.bulbs["target"], task.bulbs["other"] = task.bulbs["other"], task.bulbs["target"]
        _run(env, task.expert(env.world))      # the expert screws in the other holder's bulb
        task.bulbs["target"], task.bulbs["other"] = task.bulbs["other"], task.bulbs["target"]
        p, _ = env.world.pose(task.bulbs["other"].name)
        lp, _ = env.world.pose(task.lamp.name)
        assert np.linalg.norm(p[:2] - lp[:2]) < 0.01 and not task.success(env.world)
        env.reset_state_only(0)
        last = None
        for i, a in enumerate(task.expert(env.world)):
            if i == 2:   # the twist: let go where the bulb was lowered instead
                a = Action(last.position, last.euler, True, True)
            env.world.execute(a)
            last = a
        assert task.twisted < 0.1 and not task.success(env.world)
    finally:
        env.close()


def test_sweeping_into_the_other_dustpan_fails():
    env = TgmEnv("sweep_to_dustpan_of_size", image_size=32)
    try:
        task = env.task
        env.reset_state_only(0)
        named = task.size_name
        task.size_name = "short" if named == "tall" else "tall"
        _run(env, task.expert(env.world))
        assert task.dirt_in(env.world) == len(task.dirt)
        task.size_name = named
        assert not task.success(env.world)
    finally:
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_roles_are_named_and_the_size_factors_scale_them(task):
    for factor, role in (("mo_size", "manipulated"), ("ro_size", "receiver")):
        env = TgmEnv(task, image_size=32, perturbation=factor)
        try:
            env.reset_state_only(5)
            objs = [o for o in env.world.objects.values() if o.role == role]
            assert objs, f"{task} names no {role} object"
            assert all(abs(o.scale - 1.0) > 1e-6 for o in objs), (factor, [(o.name, o.scale) for o in objs])
        finally:
            env.close()


@pytest.fixture(scope="module")
def demos():
    """Seed 3 of each task, recorded once (32 px; the physics is the same at any image size)."""
    out = {}
    for task in TASKS:
        env = TgmEnv(task, image_size=32)
        out[task] = record_demo(env, 3)[0]
        env.close()
    return out


@pytest.mark.parametrize("task", TASKS)
def test_expert_keyframes_are_the_heuristics(task, demos):
    ep = demos[task]
    r = keyframe_agreement(ep.keyframes, discover_episode_keyframes(ep), tolerance_frames=2)
    assert r["f1"] == 1.0, r


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_gives_byte_identical_episode(task, demos):
    assert_same_episode(task, 3, first=demos[task])
