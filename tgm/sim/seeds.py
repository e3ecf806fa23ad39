"""Train and test seeds are disjoint by construction: demos draw from [0, TEST_SEED_BASE), evaluation above it."""

from __future__ import annotations

TEST_SEED_BASE = 1_000_000
REPEAT_STRIDE = 10_000


class SeedRangeError(ValueError):
    pass


def train_seeds(first: int, n: int) -> list[int]:
    if first < 0 or first + n > TEST_SEED_BASE:
        raise SeedRangeError(f"training seeds must lie in [0, {TEST_SEED_BASE}); got [{first}, {first + n})")
    return list(range(first, first + n))


def test_seed(repeat: int, episode: int) -> int:
    """The evaluation seed of episode ``episode`` in repeat ``repeat`` (the same for every variant)."""
    if not 0 <= episode < REPEAT_STRIDE:
        raise SeedRangeError(f"episode index must lie in [0, {REPEAT_STRIDE})")
    return TEST_SEED_BASE + repeat * REPEAT_STRIDE + episode
