"""The colour swap: the simulator's mask of the object the instruction names by colour, its way through the demos
and the replay (both layouts), the mixups and the swap itself."""

import numpy as np
import pytest

from tgm.augment.color_swap import BLACK_SHADE, color_swap, named_color, recolor
from tgm.augment.mixup import cross_task_mixup, intra_task_mixup
from tgm.config import ReplayConfig
from tgm.core.types import MASK_NAMED, MASK_ROBOT
from tgm.data.replay.build import build_replay
from tgm.data.replay.reader import ReplayBuffer
from tgm.data.synthetic import make_episode, write_store
from tgm.model.batch import make_sample
from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.env import TgmEnv


def _palette_name(rgb) -> str:
    return next(n for n, c in COLORS.items() if np.allclose(c, rgb[:3]))


def test_the_mask_covers_the_named_cup_and_nothing_else():
    env = TgmEnv("stack_cups", image_size=32)
    try:
        for seed in (0, 1, 2):
            env.reset(seed=seed)
            obs = env.world.observe(semantic=True)
            assert np.array_equal(obs["rgb"], env.world.observe()["rgb"])      # the mask costs no pixel
            mask = (obs["semantic"] & MASK_NAMED) > 0
            assert mask.shape == obs["depth"].shape and mask.sum() > 20
            np.testing.assert_array_equal(obs["semantic"] & MASK_ROBOT, obs["robot"] * MASK_ROBOT)   # the robot's bit
            assert obs["robot"].any() and not (mask & (obs["robot"] > 0)).any()
            base = np.asarray(COLORS[_palette_name(env.task.base.color)])
            px = obs["rgb"][mask].astype(float) / 255
            if base @ base > 0.05:      # the renderer shades the albedo by a factor: rgb is parallel to it
                shade = px @ base / (base @ base)
                np.testing.assert_allclose(px, shade[:, None] * base, atol=0.02)
            assert named_color(env.instruction) == _palette_name(env.task.base.color)
            others = sorted({_palette_name(c.color) for c in env.task.cups})
            assert env.world.scene_colors() == others
        env.close()
        env = TgmEnv("meat_off_grill", image_size=32)       # no object named by colour: an empty mask
        env.reset(seed=0)
        assert not (env.world.observe(semantic=True)["semantic"] & MASK_NAMED).any()
    finally:
        env.close()


def _masked_episode(seed: int):
    ep = make_episode("task_a", seed, instruction="stack the cups on the red one")
    ep.semantic = (ep.rgb[..., 0] > 128).astype(np.uint8)       # a mask the test can recompute per point
    ep.meta = {**ep.meta, "scene_colors": ["blue", "green"]}
    return ep


@pytest.mark.parametrize("layout", ["per_camera_images", "compact"])
def test_the_replay_carries_the_mask_per_point(tmp_path, layout):
    eps = [_masked_episode(0), make_episode("task_b", 5, variation=1)]      # the second records no mask
    write_store(tmp_path / "d", eps)
    cfg = ReplayConfig(strategy="optimized", clean=False, demo_aug_every=5, max_points=64, chunk_size=4,
                       checkers="none", observation_layout=layout)
    build_replay(tmp_path / "d", cfg, tmp_path / "r")
    buf = ReplayBuffer(tmp_path / "r")
    seen = {"task_a": 0, "task_b": 0}
    for i in range(len(buf)):
        s = buf[i]
        assert s["semantic"].shape == (len(s["points"]),) and s["semantic"].dtype == np.uint8
        if s["task"] == "task_a":
            np.testing.assert_array_equal(s["semantic"], (s["rgb"][:, 0] > 128).astype(np.uint8))
            assert s["scene_colors"] == ["blue", "green"]
            seen["task_a"] += int(s["semantic"].sum())
        else:
            assert not s["semantic"].any() and s["scene_colors"] == []
            seen["task_b"] += 1
    assert seen["task_a"] > 0 and seen["task_b"] > 0


def _cup_sample(rng, color="red", shade=None, scene=("blue",)):
    n = 200
    mask = np.zeros(n, np.uint8)
    mask[:50] = 1
    shade = rng.uniform(0.6, 0.95, n) if shade is None else shade
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    rgb[:50] = np.round(shade[:50, None] * np.asarray(COLORS[color]) * 255).astype(np.uint8)
    return make_sample(rng.uniform(-0.2, 0.2, (n, 3)), rgb, f"stack the cups on the {color} one",
                       np.zeros(8), "stack_cups", variation=0, semantic=mask, scene_colors=list(scene),
                       embedding=np.zeros(2, np.float32))


def test_the_swap_recolours_the_named_object_and_renames_it():
    rng = np.random.default_rng(0)
    embedding = {f"stack the cups on the {c} one": np.full(2, i, np.float32) for i, c in enumerate(COLOR_NAMES)}
    s = _cup_sample(rng)
    shade = s["rgb"][:50].astype(float) @ np.asarray(COLORS["red"]) / 255.0
    news = set()
    for _ in range(60):
        out = color_swap(s, rng, 1.0, embedding)
        old, new = out["color_swap"]
        news.add(new)
        assert old == "red" and new not in ("red", "blue")                  # never the scene's other colours
        assert out["instruction"] == f"stack the cups on the {new} one"
        np.testing.assert_array_equal(out["embedding"], embedding[out["instruction"]])
        np.testing.assert_array_equal(out["rgb"][50:], s["rgb"][50:])        # only the named object changes
        np.testing.assert_allclose(out["rgb"][:50] / 255.0, shade[:, None] * np.asarray(COLORS[new]), atol=3 / 255)
        assert out["points"] is s["points"] and out["action"] is s["action"]
    assert len(news) > 10
    # off: nothing drawn; no mask, no single colour named or an instruction without features: left alone
    state = rng.bit_generator.state
    assert color_swap(s, rng, 0.0, embedding) is s and rng.bit_generator.state == state
    assert color_swap({**s, "semantic": np.zeros(200, np.uint8)}, rng, 1.0, embedding)["rgb"] is s["rgb"]
    assert "color_swap" not in color_swap({**s, "instruction": "put the red cup on the blue one"}, rng, 1.0,
                                          embedding)
    assert "color_swap" not in color_swap(s, rng, 1.0, {})


def test_black_has_no_shade_to_keep():
    rgb = np.zeros((3, 3), np.uint8)
    out = recolor(rgb, np.array([True, True, False]), "black", "white")
    assert (out[:2] == round(BLACK_SHADE * 255)).all() and (out[2] == 0).all()


def test_mixups_keep_the_mask_of_the_instructions_scene_only():
    rng = np.random.default_rng(1)
    a, b = _cup_sample(rng, scene=("blue",)), _cup_sample(rng, scene=("lime",))
    intra = intra_task_mixup(a, b)             # the same goal: both named cups get the swap
    np.testing.assert_array_equal(intra["semantic"], np.concatenate([a["semantic"], b["semantic"]]))
    assert intra["scene_colors"] == ["blue", "lime"]
    other = make_sample(rng.uniform(-0.2, 0.2, (30, 3)), np.zeros((30, 3)), "open the drawer", np.zeros(8),
                        "open_drawer")
    cross = cross_task_mixup([a, {**b, "instruction": "stack the cups on the lime one", "task": "x"}, other])
    assert cross["semantic"].shape == (430,)
    assert cross["semantic"][:200].sum() == 50 and not cross["semantic"][200:].any()   # distractors: no mask


def test_the_distractor_adds_a_scene_naming_another_colour_to_placing_samples():
    from tgm.augment.color_swap import color_distractor
    from tgm.augment.mixup import MixupPool

    rng = np.random.default_rng(2)
    placing = {**_cup_sample(rng, "red", scene=("blue",)), "gripper_open": 0.0}
    partners = [_cup_sample(rng, "red", scene=("lime",)),         # names the same colour: never
                _cup_sample(rng, "green", scene=("red",)),        # has a red cup: never
                _cup_sample(rng, "navy", scene=("lime",))]        # the only valid partner
    pool = MixupPool([placing, *partners], rng)
    for _ in range(10):
        out = color_distractor(placing, rng, 1.0, pool)
        assert out["color_distractor"] == "navy" and len(out["points"]) == 400
        np.testing.assert_array_equal(out["points"][200:], partners[2]["points"])
        np.testing.assert_array_equal(out["semantic"], np.concatenate([placing["semantic"], np.zeros(200)]))
        assert out["action"] is placing["action"] and out["instruction"] == placing["instruction"]
    grasping = {**placing, "gripper_open": 1.0}                   # the next action grasps: left alone
    assert color_distractor(grasping, rng, 1.0, pool) is grasping
    state = rng.bit_generator.state
    assert color_distractor(placing, rng, 0.0, pool) is placing and rng.bit_generator.state == state
