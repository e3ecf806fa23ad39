import pytest
import torch

from tgm.config import ModelConfig
from tgm.model.encoders import ScratchEncoder
from tgm.model.text import MiniLMTextEncoder, build_text_encoder, minilm_model_dir

torch.set_num_threads(1)


@pytest.mark.integration
def test_minilm_offline_embeddings_and_disk_cache(tmp_path):
    assert (minilm_model_dir() / "model.safetensors").exists()
    cache = tmp_path / "text.safetensors"
    enc = build_text_encoder(ModelConfig(), cache_path=cache)
    texts = ["stack the red cup on the black cup", "stack the red cup on the black cup", "open the drawer"]
    e = enc.encode(texts)
    assert e.shape == (3, 384) and torch.allclose(e.norm(dim=1), torch.ones(3), atol=1e-4)
    assert torch.equal(e[0], e[1]) and not torch.allclose(e[0], e[2])
    # a related instruction is closer than an unrelated one: a real sentence encoder, not a hash
    near = enc.encode(["put the red cup onto the black cup"])[0]
    assert near @ e[0] > near @ e[2] + 0.2
    # a fresh encoder answers cached instructions from disk without loading the model
    enc2 = MiniLMTextEncoder(cache_path=cache)
    e2 = enc2.encode(texts[:1])
    assert enc2._model is None and torch.allclose(e2[0], e[0])


@pytest.mark.integration
def test_minilm_token_features_tell_one_word_apart(tmp_path):
    from tgm.model.text import instruction_features

    enc = build_text_encoder(ModelConfig(), cache_path=tmp_path / "text.safetensors")
    texts = ["open the top drawer", "open the bottom drawer"]
    f = instruction_features(enc, texts, 8)
    assert f.shape == (2, 9, 384)
    assert torch.allclose(f[:, 0], enc.encode(texts))                     # row 0: the pooled embedding
    rows = f[:, 1:].abs().sum(-1) > 0                                        # [CLS] open the top drawer [SEP]
    assert rows.sum(1).tolist() == [6, 6] and not rows[:, 6:].any()          # then zero padding
    # the word that differs has its own, clearly different, token feature; the shared words stay close
    cos = torch.nn.functional.cosine_similarity(f[0, 1:7], f[1, 1:7], dim=-1)
    assert cos[3] < cos[[1, 2, 4]].min() - 0.1, cos
    assert instruction_features(enc, texts, 2).shape == (2, 3, 384)          # truncation
    assert instruction_features(enc, texts, 0).shape == (2, 1, 384)
    # cached: a fresh encoder answers from disk without loading the model
    enc2 = MiniLMTextEncoder(cache_path=tmp_path / "text.safetensors")
    assert torch.allclose(instruction_features(enc2, texts, 8), f) and enc2._model is None


def test_scratch_encoder_scales_and_film():
    enc = ScratchEncoder(8, [8, 16, 32], cond_dim=4)
    x = torch.randn(2, 8, 16, 16)
    feats = enc(x, torch.zeros(2, 4))
    assert [tuple(f.shape) for f in feats] == [(2, 8, 16, 16), (2, 16, 8, 8), (2, 32, 4, 4)]
    # FiLM starts as the identity, and the condition changes the features once it is trained
    same = enc(x, torch.randn(2, 4))
    assert all(torch.allclose(a, b) for a, b in zip(feats, same))
    torch.nn.init.normal_(enc.blocks[0].film.proj.weight)
    assert not torch.allclose(enc(x, torch.randn(2, 4))[0], feats[0])


def _views(size=16, seed=0):
    import numpy as np

    from tgm.model.render import render_views

    rng = np.random.default_rng(seed)
    pts = rng.uniform([-0.3, -0.4, 0.0], [0.5, 0.4, 0.3], (400, 3)).astype(np.float32)
    rgb = rng.integers(0, 60, (400, 3)).astype(np.uint8)          # dark objects
    return render_views(torch.tensor(pts), torch.tensor(rgb), size=size, invert=True)


def test_default_fusion_encodes_the_view_and_its_inverse_apart_then_fuses_every_scale():
    """The paper's colour inversion branch (Sec. III-B): both streams through the whole shared encoder, a fusion
    module on the encoded features; the depth branch is the same design with depth in place of the inverse."""
    import torch.nn.functional as F

    from tgm.model.color_inversion import ColorInversionBranch, color_streams

    assert ModelConfig().stream_fusion == "all_scales"
    views = _views()
    enc = ScratchEncoder(8, [8, 16, 32], cond_dim=4, stem_stride=2)
    branch = ColorInversionBranch(enc, "invert")
    assert branch.fusion_mode == "all_scales"
    cond = torch.randn(3, 4)
    feats = branch(views, cond)
    rgb, inv = color_streams(views, "invert")
    a, b = enc(rgb, cond), enc(inv, cond)                            # each stream alone through the encoder
    manual = [F.gelu(conv(torch.cat([x, y], 1))) for conv, x, y in zip(branch.fusion.fuse, a, b)]
    assert len(feats) == 3
    for f, m in zip(feats, manual):
        assert torch.allclose(f, m, atol=1e-5)
    # one encoder shared by the streams; the depth branch has exactly the same modules and parameter count
    n = lambda m: sum(p.numel() for p in m.parameters())  # noqa: E731
    depth = ColorInversionBranch(ScratchEncoder(8, [8, 16, 32], cond_dim=4, stem_stride=2), "depth")
    none = ColorInversionBranch(ScratchEncoder(8, [8, 16, 32], cond_dim=4, stem_stride=2), "none")
    assert n(depth) == n(branch) and n(none) == n(enc) and none.fusion.fuse is None
    assert [t.shape for t in depth(views, cond)] == [t.shape for t in feats]
    # the cheaper stem fusion stays available: only the first block per stream
    stem = ColorInversionBranch(enc, "invert", "stem")
    sf = stem(views, cond)
    assert [t.shape for t in sf] == [t.shape for t in feats] and len(stem.fusion.fuse) == 1
