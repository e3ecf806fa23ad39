"""The three seed ranges (training demos, validation, test) never overlap (tgm.sim.seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from tgm.sim.seeds import (
    REPEAT_STRIDE,
    TEST_SEED_BASE,
    VAL_REPEATS,
    VAL_SEED_BASE,
    SeedRangeError,
    split_of,
    train_seeds,
    val_seed,
)
from tgm.sim.seeds import test_seed as held_out_test_seed


def test_the_definition():
    assert (VAL_SEED_BASE, TEST_SEED_BASE, REPEAT_STRIDE) == (500_000, 1_000_000, 10_000)
    assert val_seed(0, 0) == 500_000 and val_seed(3, 7) == 530_007 and val_seed(VAL_REPEATS - 1, 9_999) == 999_999
    assert held_out_test_seed(0, 0) == 1_000_000 and held_out_test_seed(2, 5) == 1_020_005
    assert train_seeds(499_990, 10)[-1] == 499_999


def test_the_three_ranges_never_overlap():
    rng = np.random.default_rng(0)
    # every (repeat, episode) pair at the range edges plus many random ones
    edges = [(r, e) for r in (0, 1, 2, VAL_REPEATS - 1) for e in (0, 1, REPEAT_STRIDE - 2, REPEAT_STRIDE - 1)]
    pairs = edges + [(int(r), int(e)) for r, e in zip(rng.integers(0, VAL_REPEATS, 5000),
                                                      rng.integers(0, REPEAT_STRIDE, 5000))]
    val = {val_seed(r, e) for r, e in pairs}
    test = {held_out_test_seed(r, e) for r, e in pairs}
    starts = [0, 1, 1000, 250_000, VAL_SEED_BASE - 100, *rng.integers(0, VAL_SEED_BASE - 100, 200).tolist()]
    train = {s for first in starts for s in train_seeds(int(first), 100)}
    assert not (train & val) and not (train & test) and not (val & test)
    assert max(train) < VAL_SEED_BASE <= min(val) and max(val) < TEST_SEED_BASE <= min(test)
    assert {split_of(s) for s in train} == {"train"} and {split_of(s) for s in val} == {"val"}
    assert {split_of(s) for s in test} == {"test"}
    # one seed per (repeat, episode): distinct pairs give distinct seeds within each held-out range
    assert len(val) == len(set(pairs)) == len(test)


def test_out_of_range_requests_are_refused():
    with pytest.raises(SeedRangeError, match=r"\[0, 500000\)"):
        train_seeds(VAL_SEED_BASE - 5, 10)          # would reach the validation range
    with pytest.raises(SeedRangeError):
        train_seeds(-1, 3)
    with pytest.raises(SeedRangeError, match="episode index"):
        val_seed(0, REPEAT_STRIDE)
    with pytest.raises(SeedRangeError, match="repeat index"):
        val_seed(VAL_REPEATS, 0)                    # would reach the test range
    with pytest.raises(SeedRangeError, match="episode index"):
        held_out_test_seed(0, -1)


def test_plan_episodes_draws_each_split_from_its_range():
    from tgm.evaluate.plan import EvaluationError, plan_episodes

    for split in ("train", "val", "test"):
        specs, _ = plan_episodes("rlbench", ["meat_off_grill"], ["none"], 3, 2, split, train_first_seed=10)
        assert {split_of(s["seed"]) for s in specs} == {split} and {s["split"] for s in specs} == {split}
        assert len({s["seed"] for s in specs}) == 6
    val, _ = plan_episodes("rlbench", ["meat_off_grill"], ["none"], 2, 2, "val")
    assert [s["seed"] for s in val] == [val_seed(0, 0), val_seed(0, 1), val_seed(1, 0), val_seed(1, 1)]
    with pytest.raises(EvaluationError, match="valid: train, val, test"):
        plan_episodes("rlbench", ["meat_off_grill"], ["none"], 1, 1, "validation")
