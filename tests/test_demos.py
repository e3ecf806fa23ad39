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
