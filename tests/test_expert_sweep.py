"""The long sweeps (marked slow; `pytest -m slow`): every task's expert succeeds on at least 98% of 50 seeds,
and on at least 95% of 20 seeds under each COLOSSEUM factor that applies to it."""

from __future__ import annotations

import pytest

from tgm.sim.env import TgmEnv
from tgm.sim.expert import check_expert
from tgm.sim.perturb import FACTORS
from tgm.sim.tasks import TASK_NAMES, get_task

pytestmark = pytest.mark.slow


def _rate(task: str, seeds, perturbation=None) -> tuple[float, list]:
    env = TgmEnv(task, image_size=32, perturbation=perturbation)
    results = [(s, check_expert(env, s)) for s in seeds]
    env.close()
    failed = [(s, cause) for s, (ok, cause) in results if not ok]
    return 1 - len(failed) / len(results), failed


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_succeeds_on_98_percent_of_50_seeds(task):
    rate, failed = _rate(task, range(50))
    assert rate >= 0.98, f"{task}: {rate:.0%}, failures {failed}"


@pytest.mark.parametrize("factor", list(FACTORS))
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_succeeds_under_each_factor(task, factor):
    if factor in get_task(task).unsupported_factors:
        pytest.skip(f"{factor} does not apply to {task}: {get_task(task).unsupported_factors[factor]}")
    rate, failed = _rate(task, range(100, 120), factor)
    assert rate >= 0.95, f"{task}/{factor}: {rate:.0%}, failures {failed}"
