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
    u = generate_demos(["open_drawer"], 3, tmp_path / "u", seed=0, workers=1, image_size=16, progress=False,
                       balance_variations=False)
    want = Counter(str(seed_variation("open_drawer", s)) for s in range(3))
    assert u["variations"]["open_drawer"] == dict(want)


def test_demo_options_are_generate_demos_defaults_for_the_default_config():
    import inspect

    from tgm.config import DemoConfig, SimConfig
    from tgm.data.demos import demo_options

    opts = demo_options(DemoConfig(), SimConfig())
    params = inspect.signature(generate_demos).parameters
    for k, v in opts.items():
        if k == "cameras":
            from tgm.sim.cameras import CAMERA_NAMES

            assert v == list(CAMERA_NAMES)
        else:
            assert params[k].default == v, k
    assert demo_options(DemoConfig().model_dump(), SimConfig().model_dump()) == opts


def test_demos_use_the_configured_cameras_keyframe_limit_and_attempts(tmp_path):
    from tgm.config import DemoConfig, SimConfig
    from tgm.data.demos import demo_options
    from tgm.data.episodes import EpisodeStore, load_episode

    opts = demo_options(DemoConfig(workers=1), SimConfig(image_size=16, cameras=["front", "wrist"]))
    m = generate_demos(["open_drawer"], 1, tmp_path / "cams", progress=False, **opts)
    (entry,) = EpisodeStore(tmp_path / "cams").entries()
    assert not m["incomplete"] and load_episode(tmp_path / "cams" / entry["file"]).camera_names == ["front", "wrist"]
    # no demo fits in one keyframe: every attempt fails, and attempts stop at int(episodes * factor) + 5
    opts = demo_options(DemoConfig(workers=1, max_attempts_factor=1.0), SimConfig(image_size=16,
                                                                                  max_episode_keyframes=1))
    m = generate_demos(["open_drawer"], 2, tmp_path / "none", progress=False, **opts)
    assert m["incomplete"] == {"open_drawer": 0} and m["failed_discarded"] == {"open_drawer": 7}
    index = json.loads((tmp_path / "none" / "index.json").read_text())
    assert set(index["failed"].values()) == {"too_many_keyframes"}


def test_name_each_records_one_scene_once_per_cup_the_instruction_can_name(tmp_path):
    """stack_cups' seed 0 has three cups of unique colours: three demos of the same scene, each naming another
    cup and releasing onto it; seed 1 (black mode: two black cups) can name its base only."""
    import numpy as np
    import pytest

    from tgm.data.episodes import EpisodeStore
    from tgm.sim.env import NoSuchNaming

    m = generate_demos(["stack_cups"], 5, tmp_path / "d", seed=0, workers=1, image_size=16, progress=False,
                       balance_variations=False, name_each=True)
    assert m["episodes"] == {"stack_cups": 5} and m["failed_discarded"] == {"stack_cups": 0} and m["name_each"]
    store = EpisodeStore(tmp_path / "d")
    names = sorted(e["file"] for e in store.entries())
    assert names == ["stack_cups_seed0000000.npz", "stack_cups_seed0000000_named1.npz",
                     "stack_cups_seed0000000_named2.npz", "stack_cups_seed0000001.npz", "stack_cups_seed0000002.npz"]
    eps = [store.load(n) for n in names[:3]]
    assert all(np.array_equal(eps[0].depth[0], e.depth[0]) for e in eps)              # one scene
    assert len({e.instruction for e in eps}) == 3 and len({e.variation for e in eps}) == 3
    releases = np.array([e.keyframe_actions[1][:2] for e in eps])                       # onto the named cup
    assert min(np.linalg.norm(releases[i] - releases[j]) for i in range(3) for j in range(i)) > 0.1
    assert [e.meta.get("named", 0) for e in eps] == [0, 1, 2]
    again = generate_demos(["stack_cups"], 5, tmp_path / "d", seed=0, workers=1, image_size=16, progress=False,
                           balance_variations=False, name_each=True)
    assert again["new_episodes"] == 0 and again["new_failures"] == 0
    env = TgmEnv("stack_cups", image_size=16, perturbation="mo_color")
    with pytest.raises(NoSuchNaming, match="unperturbed"):
        env.reset(seed=0, options={"named": 1})
    env.close()
