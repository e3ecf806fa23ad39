"""Articulated tasks: the expert succeeds on fixed seeds and an untouched scene fails the success check."""

from __future__ import annotations

import pytest

from tgm.sim.env import TgmEnv
from tgm.sim.expert import check_expert

TASKS = ["open_drawer", "put_item_in_drawer", "put_money_in_safe", "turn_tap"]


@pytest.fixture(scope="module", params=TASKS)
def env(request):
    e = TgmEnv(request.param, image_size=64)
    yield e
    e.close()


def test_untouched_scene_fails(env):
    for seed in (0, 3):
        env.reset_state_only(seed)
        assert not env.task.success(env.world), f"{env.task_name} seed {seed} succeeds without acting"


def test_expert_succeeds(env):
    for seed in (0, 2):
        ok, cause = check_expert(env, seed)
        assert ok, f"{env.task_name} seed {seed}: {cause}"


def test_unsupported_factors_are_declared():
    from tgm.sim.perturb import FACTORS
    from tgm.sim.tasks import get_task

    for name in TASKS:
        t = get_task(name)
        assert set(t.unsupported_factors) <= set(FACTORS)
        assert all(isinstance(v, str) and v for v in t.unsupported_factors.values())
        assert len(t.instructions(0)) >= 3
