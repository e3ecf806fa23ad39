"""The policy folder: one writer, one reader, a format check; a round trip gives the same network and features."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tgm.config import load_config
from tgm.model.policy import TGMPolicyNet, load_checkpoint_policy
from tgm.model.policy_folder import FORMAT, PolicyFolderError, read_policy_folder, write_policy_folder


@pytest.fixture()
def folder(tmp_path):
    cfg = load_config("smoke", "full", ["model.widths=[8,16]", "model.render.image_size=16",
                                        "model.render.stage2_image_size=16", "model.transformer_layers=2"])
    torch.manual_seed(0)
    net = TGMPolicyNet(cfg.model)
    rng = np.random.default_rng(0)
    emb = {t: rng.normal(size=(1 + cfg.model.text_tokens, net.text_dim)).astype(np.float32) for t in ("b", "a")}
    write_policy_folder(tmp_path / "policy", net, cfg.model_dump(mode="json"), emb)
    return tmp_path / "policy", net, emb


def test_round_trip_gives_the_same_weights_features_and_config(folder):
    path, net, emb = folder
    back, feats, meta = read_policy_folder(path)
    assert meta["format"] == FORMAT and meta["instructions"] == ["a", "b"]
    want, got = net.state_dict(), back.state_dict()
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)
    assert feats.keys() == emb.keys() and all(np.array_equal(feats[k], emb[k]) for k in emb)
    assert back.cfg == net.cfg and not back.training
    pol = load_checkpoint_policy(path.parent, device="cpu")        # a run folder holding policy/ works too
    assert pol.net.device == torch.device("cpu") and pol.max_points == meta["config"]["replay"]["max_points"]


@pytest.mark.parametrize("fmt", [1, 3, None])
def test_another_format_is_refused_with_its_number(folder, fmt):
    path = folder[0]
    meta = json.loads((path / "policy.json").read_text())
    meta["format"] = fmt
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFolderError, match=f"format {fmt!r}, this tgm reads format {FORMAT}"):
        read_policy_folder(path)


def test_altered_weights_are_refused(folder):
    path = folder[0]
    blob = bytearray((path / "model.safetensors").read_bytes())
    blob[-1] ^= 1
    (path / "model.safetensors").write_bytes(bytes(blob))
    with pytest.raises(PolicyFolderError, match="checksum differs"):
        read_policy_folder(path)


def test_batched_prediction_matches_one_row_at_a_time(folder):
    """What the pyfunc model serves: B observations in one forward pass give each row's own action."""
    pol = load_checkpoint_policy(folder[0])
    rng = np.random.default_rng(3)
    ext = np.tile(np.eye(4, dtype=np.float32), (2, 1, 1))
    ext[:, 2, 3] = 0.8
    obs = [{"rgb": rng.integers(0, 255, (2, 16, 16, 3), dtype=np.uint8),
            "depth": rng.uniform(0.5, 0.9, (2, 16, 16)).astype(np.float32),
            "intrinsics": np.tile(np.array([[16, 0, 8], [0, 16, 8], [0, 0, 1]], np.float32), (2, 1, 1)),
            "extrinsics": ext, "gripper_open": np.float32(g)} for g in (1.0, 0.0)]
    batched = pol.act_batch(obs, ["a", "b"])
    rows = []
    for o, t in zip(obs, ["a", "b"]):
        pol.reset({"seed": 0})
        rows.append(pol.act(o, t).to_array())
    assert batched.shape == (2, 8) and batched.dtype == np.float32
    np.testing.assert_allclose(batched, np.stack(rows), atol=1e-5)


def test_an_evaluation_folder_is_not_resumed_for_a_policy_retrained_in_place(folder, tmp_path):
    from tgm.evaluate.suites import evaluate

    path, net, emb = folder
    kw = dict(policy_spec=str(path), tasks=["stack_blocks"], episodes=1, workers=0, out_dir=tmp_path / "eval",
              progress=False, limit=0)
    evaluate(**kw)
    evaluate(**kw)                                                 # the same weights: resumes
    with torch.no_grad():
        next(net.parameters()).add_(1.0)
    cfg = json.loads((path / "policy.json").read_text())["config"]
    write_policy_folder(path, net, cfg, emb)                       # retrained into the same folder
    with pytest.raises(ValueError, match="policy_weights"):
        evaluate(**kw)


def test_a_policy_written_before_the_grounding_was_the_recipe_loads_without_it(tmp_path):
    """A policy.json without the colour-grounding keys (written before they became the defaults) was trained
    without the grounding: it loads with the grounding off, weights and all."""
    from tgm.model.network import ColorGrounding

    off = ["model.color_grounding=0", "model.color_grounding_loss=0", "model.color_grounding_teacher=false"]
    cfg = load_config("smoke", "full", ["model.widths=[8,16]", "model.render.image_size=16",
                                        "model.render.stage2_image_size=16", *off])
    net = TGMPolicyNet(cfg.model)
    config = cfg.model_dump(mode="json")
    for key in ("color_grounding", "color_grounding_loss", "color_grounding_teacher", "color_grounding_oracle"):
        del config["model"][key]
    write_policy_folder(tmp_path / "policy", net, config, {"a": np.zeros((1 + cfg.model.text_tokens, net.text_dim),
                                                                        np.float32)})
    back, _, _ = read_policy_folder(tmp_path / "policy")
    assert back.cfg.color_grounding == 0 and not back.cfg.color_grounding_teacher
    assert not any(isinstance(m, ColorGrounding) for m in back.modules())
