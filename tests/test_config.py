"""Typed configs with strict keys: presets state scale, variants state only their difference from full."""

from __future__ import annotations

import pytest
import yaml

from tgm.config import (
    ABLATIONS_DIR,
    PRESETS,
    VARIANTS,
    ConfigError,
    load_config,
    parse_override,
)


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_every_preset_and_variant_loads(preset, variant):
    cfg = load_config(preset, variant)
    assert cfg.preset == preset and cfg.variant == variant


def test_a_typo_is_an_error_listing_the_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['stepz'\].*valid keys: .*'steps'"):
        load_config("smoke", "full", ["train.stepz=3"])
    with pytest.raises(ConfigError, match="unknown key"):
        load_config("smoke", "full", ["trian.steps=3"])
    with pytest.raises(ConfigError, match="valid presets"):
        load_config("quik")
    with pytest.raises(ConfigError, match="valid variants"):
        load_config("quick", "ful")


def test_overrides_are_typed():
    cfg = load_config("smoke", "full", ["train.steps=77", "demos.tasks=[stack_cups, push_buttons]"])
    assert cfg.train.steps == 77 and cfg.demos.tasks == ["stack_cups", "push_buttons"]
    with pytest.raises(ConfigError, match="train.steps"):
        load_config("smoke", "full", ["train.steps=many"])
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_override("train.steps")


def test_variants_state_only_their_difference_from_full():
    full = load_config("quick", "full").model_dump()
    expected = {"wo_ctm": {"augment"}, "wo_itm": {"augment"}, "wo_cib": {"model"}, "depth_branch": {"model"},
                "baseline": {"replay", "model", "augment"}}
    for v, sections in expected.items():
        cfg = load_config("quick", v).model_dump()
        changed = {k for k in full if k not in ("variant",) and cfg[k] != full[k]}
        assert changed == sections, v
    assert yaml.safe_load((ABLATIONS_DIR / "variants" / "full.yaml").read_text()) in ({}, None)
    b = load_config("quick", "baseline")
    assert b.replay.strategy == "conventional" and not b.replay.clean and b.model.color_stream == "none"
    assert not b.augment.mixup.intra_task and not b.augment.mixup.cross_task
