"""The demos stage: variation balancing (seeds of a variation at its quota are skipped)."""

from __future__ import annotations

import json
from collections import Counter

from tgm.data.demos import generate_demos
from tgm.sim.env import TgmEnv, seed_variation


def test_seed_variation_is_what_the_env_draws():
    env = TgmEnv("open_drawer", image_size=16)
    try:
        for seed in range(6):
            env.reset_state_only(seed)
            assert env.variation == seed_variation("open_drawer", seed)
    finally:
        env.close()


def test_balanced_demos_give_every_variation_its_share(tmp_path):
    m = generate_demos(["open_drawer"], 3, tmp_path / "b", seed=0, workers=1, image_size=16, progress=False,
                       balance_variations=True)
    assert m["variations"]["open_drawer"] == {"0": 1, "1": 1, "2": 1}
    index = json.loads((tmp_path / "b" / "index.json").read_text())
    seeds = sorted(e["seed"] for e in index["episodes"].values())
    # the first seed of each variation, in seed order
    first = {}
    for s in range(200):
        first.setdefault(seed_variation("open_drawer", s), s)
    assert seeds == sorted(first.values())
    # unbalanced: simply the first seeds
    u = generate_demos(["open_drawer"], 3, tmp_path / "u", seed=0, workers=1, image_size=16, progress=False)
    want = Counter(str(seed_variation("open_drawer", s)) for s in range(3))
    assert u["variations"]["open_drawer"] == dict(want)
