"""Articulated tasks: the expert succeeds on fixed seeds and an untouched scene fails the success check."""

from __future__ import annotations

from task_helpers import assert_expert_succeeds, assert_untouched_scene_fails, env_fixture

TASKS = ["open_drawer", "put_item_in_drawer", "put_money_in_safe", "turn_tap"]


env = env_fixture(TASKS, image_size=64)


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 3), settle_s=None)


def test_expert_succeeds(env):
    assert_expert_succeeds(env, (0, 2))


def test_unsupported_factors_are_declared():
    from tgm.sim.perturb import FACTORS
    from tgm.sim.tasks import get_task

    for name in TASKS:
        t = get_task(name)
        assert set(t.unsupported_factors) <= set(FACTORS)
        assert all(isinstance(v, str) and v for v in t.unsupported_factors.values())
        assert len(t.instructions(0)) >= 3
