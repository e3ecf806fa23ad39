"""Variants differ in their mechanism and nothing else, in every preset.

For every preset in ``ablations/presets/`` and every variant in ``tgm.config.VARIANTS`` (a new variant file listed
there is covered without touching this test): the resolved configuration differs from ``full``'s of the same preset
in exactly the keys that the variant's file sets. Presets may change scale and shared hyperparameters, never a key
that a variant file sets, and never a method choice (so "full" is the same method in every preset).
"""

from __future__ import annotations

import pytest
import yaml

from tgm import config
from tgm.config import ABLATIONS_DIR, VARIANTS, load_config

PRESET_FILES = sorted((ABLATIONS_DIR / "presets").glob("*.yaml"))
PRESETS = [p.stem for p in PRESET_FILES]

# method choices: what a variant may switch and what the paper's method fixes; a preset states none of them
# (a dotted prefix covers every key under it)
METHOD_KEYS = (
    "augment",
    "replay.strategy", "replay.clean", "replay.cleaning", "replay.demo_aug_every",
    "model.color_stream", "model.stream_fusion", "model.coarse_to_fine", "model.vision_encoder",
    "model.text_encoder", "model.proprio", "model.text_tokens", "model.language_tokens", "model.action_patch",
    "model.rotation_sigma_bins", "model.render.stage2_noise_m", "model.render.heatmap_sigma_px",
    "train.task_balance", "train.keyframe_period", "train.demo_aug_period", "train.optimizer", "train.ema_decay",
)


def flatten(d: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} -> {"a.b": 1}; lists and scalars are leaves."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _file_keys(kind: str, name: str) -> set[str]:
    data = yaml.safe_load((ABLATIONS_DIR / kind / f"{name}.yaml").read_text()) or {}
    return set(flatten(data))


def _resolved(preset: str, variant: str) -> dict:
    d = flatten(load_config(preset, variant).model_dump(mode="json"))
    d.pop("variant")
    return d


def test_the_configs_names_are_the_folders_files():
    """``tgm.config.PRESETS`` and ``VARIANTS`` (the CLI's choices) name exactly the files of ablations/."""
    assert set(config.PRESETS) == set(PRESETS) and len(config.PRESETS) == len(PRESETS)
    assert set(VARIANTS) == {p.stem for p in (ABLATIONS_DIR / "variants").glob("*.yaml")}
    assert len(set(VARIANTS)) == len(VARIANTS)
    assert _file_keys("variants", "full") == set()                 # full is the defaults


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_variant_differs_from_full_in_exactly_its_mechanism_keys(preset, variant):
    full, other = _resolved(preset, "full"), _resolved(preset, variant)
    assert set(full) == set(other)
    differing = {k for k in full if full[k] != other[k]}
    mechanism = _file_keys("variants", variant)
    assert differing == mechanism, (
        f"{variant} in {preset}: differs from full in {sorted(differing - mechanism)} beyond its file, and not in "
        f"{sorted(mechanism - differing)} that its file sets (a key set to full's value is no mechanism)")


@pytest.mark.parametrize("preset", PRESETS)
def test_presets_never_set_a_variant_key_or_a_method_choice(preset):
    keys = _file_keys("presets", preset)
    variant_keys = set().union(*(_file_keys("variants", v) for v in VARIANTS))
    clash = {k for k in keys for v in variant_keys if k == v or k.startswith(v + ".") or v.startswith(k + ".")}
    assert not clash, f"preset {preset} sets {sorted(clash)}, which a variant file sets"
    method = {k for k in keys for m in METHOD_KEYS if k == m or k.startswith(m + ".")}
    assert not method, f"preset {preset} sets method choices {sorted(method)}: make them defaults in tgm/config.py"


def test_full_is_the_same_method_in_every_preset():
    method = {p: {k: v for k, v in _resolved(p, "full").items() if any(k == m or k.startswith(m + ".")
                                                                        for m in METHOD_KEYS)}
              for p in PRESETS}
    first = method[PRESETS[0]]
    for p in PRESETS[1:]:
        assert method[p] == first, {k: (first[k], method[p][k]) for k in first if first[k] != method[p][k]}


def test_the_baseline_shares_task_balance_and_full_uses_the_papers_fusion():
    for p in PRESETS:
        base, full = load_config(p, "baseline"), load_config(p, "full")
        assert base.train.task_balance == full.train.task_balance != "none"
        assert full.model.stream_fusion == load_config(p, "depth_branch").model.stream_fusion == "all_scales"
