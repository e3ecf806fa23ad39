"""Three disjoint seed ranges: training (the demos), validation, test.

* training: [0, VAL_SEED_BASE) = [0, 500_000): the seeds the expert demonstrations are generated from;
* validation: [VAL_SEED_BASE, TEST_SEED_BASE) = [500_000, 1_000_000): ``val_seed(repeat, episode)``. The in-training
  closed-loop checks (and so the Scenario A/B/C diagnosis) and every recipe choice use these;
* test: [TEST_SEED_BASE, ...) = [1_000_000, ...): ``test_seed(repeat, episode)``, for the reported tables only.

A seed's range is a pure function of its value (``split_of``), so no seed is ever in two ranges.
"""

from __future__ import annotations

VAL_SEED_BASE = 500_000
TEST_SEED_BASE = 1_000_000
REPEAT_STRIDE = 10_000
SPLITS = ("train", "val", "test")
# repeats per held-out range: validation seeds of every repeat stay below TEST_SEED_BASE
VAL_REPEATS = (TEST_SEED_BASE - VAL_SEED_BASE) // REPEAT_STRIDE


class SeedRangeError(ValueError):
    pass


def train_seeds(first: int, n: int) -> list[int]:
    """Training seeds ``first .. first + n - 1``; the whole range must lie in [0, VAL_SEED_BASE)."""
    if first < 0 or n < 0 or first + n > VAL_SEED_BASE:
        raise SeedRangeError(f"training seeds must lie in [0, {VAL_SEED_BASE}); got [{first}, {first + n})")
    return list(range(first, first + n))


def _check_index(repeat: int, episode: int, max_repeats: int | None = None) -> None:
    if not 0 <= episode < REPEAT_STRIDE:
        raise SeedRangeError(f"episode index must lie in [0, {REPEAT_STRIDE}); got {episode}")
    if repeat < 0 or (max_repeats is not None and repeat >= max_repeats):
        hi = "" if max_repeats is None else f", {max_repeats}"
        raise SeedRangeError(f"repeat index must lie in [0{hi}); got {repeat}")


def val_seed(repeat: int, episode: int) -> int:
    """The validation seed of episode ``episode`` in repeat ``repeat`` (in [VAL_SEED_BASE, TEST_SEED_BASE))."""
    _check_index(repeat, episode, VAL_REPEATS)
    return VAL_SEED_BASE + repeat * REPEAT_STRIDE + episode


def test_seed(repeat: int, episode: int) -> int:
    """The evaluation seed of episode ``episode`` in repeat ``repeat`` (the same for every variant)."""
    _check_index(repeat, episode)
    return TEST_SEED_BASE + repeat * REPEAT_STRIDE + episode


test_seed.__test__ = False   # not a pytest test, though its name starts with test_


def split_of(seed: int) -> str:
    """The range a seed belongs to: 'train', 'val' or 'test'."""
    if seed < 0:
        raise SeedRangeError(f"seeds are non-negative; got {seed}")
    return "train" if seed < VAL_SEED_BASE else "val" if seed < TEST_SEED_BASE else "test"


__all__ = ["VAL_SEED_BASE", "TEST_SEED_BASE", "REPEAT_STRIDE", "VAL_REPEATS", "SPLITS", "SeedRangeError",
           "train_seeds", "val_seed", "test_seed", "split_of"]
