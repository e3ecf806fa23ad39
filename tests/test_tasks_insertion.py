"""The insertion-group tasks: close_jar, meat_off_grill, insert_onto_square_peg, place_shape_in_shape_sorter.

Per task: the scripted expert succeeds on fixed seeds, an untouched scene fails the success check, and the
expert still succeeds with every perturbation factor active at once (sizes included). The 50-seed sweeps live
in benchmarks/expert_sweep.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.env import TgmEnv
from tgm.sim.expert import check_expert
from tgm.sim.tasks import get_task
from tgm.sim.tasks._bodies import plate_with_holes
from task_helpers import assert_expert_succeeds, assert_untouched_scene_fails, env_fixture

TASKS = ["close_jar", "meat_off_grill", "insert_onto_square_peg", "place_shape_in_shape_sorter"]


env = env_fixture(TASKS, image_size=None)


def test_expert_succeeds_on_fixed_seeds(env):
    assert_expert_succeeds(env, (0, 1))


def test_untouched_scene_fails(env):
    assert_untouched_scene_fails(env, (0, 1))


@pytest.mark.parametrize("task", TASKS)
def test_expert_under_all_factors(task):
    e = TgmEnv(task, perturbation="all_factors")
    try:
        ok, cause = check_expert(e, 3)
        assert ok, cause
    finally:
        e.close()


@pytest.mark.parametrize("task", TASKS)
def test_instructions_and_roles(task):
    t = get_task(task)
    for v in range(t.n_variations):
        ins = t.instructions(v)
        assert len(ins) >= 3 and len(set(ins)) == len(ins)
    assert len({t.instructions(v)[0] for v in range(t.n_variations)}) == t.n_variations
    e = TgmEnv(task)
    try:
        e.reset_state_only(0)
        roles = {o.role for o in e.world.objects.values()}
        assert {"manipulated", "receiver"} <= roles
    finally:
        e.close()


def test_plate_with_holes_covers_exactly_the_complement():
    holes = [[(-0.05, 0.0, 0.02, 0.02)], [(0.05, 0.0, 0.03, 0.01), (0.05, 0.0, 0.01, 0.03)]]
    boxes = plate_with_holes((0.1, 0.06), holes)
    area = sum(4 * bx * by for bx, by, _, _ in boxes)
    hole_area = 0.04 * 0.04 + (0.06 * 0.02 + 0.02 * 0.06 - 0.02 * 0.02)
    assert np.isclose(area, 0.2 * 0.12 - hole_area)
    rng = np.random.default_rng(0)
    for x, y in rng.uniform((-0.1, -0.06), (0.1, 0.06), size=(500, 2)):
        covered = sum(abs(x - cx) < bx and abs(y - cy) < by for bx, by, cx, cy in boxes)
        in_hole = any(abs(x - r[0]) < r[2] and abs(y - r[1]) < r[3] for h in holes for r in h)
        assert covered == (0 if in_hole else 1)
