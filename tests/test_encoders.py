import pytest
import torch

from tgm.config import ModelConfig
from tgm.model.encoders import MiniLMTextEncoder, ScratchEncoder, build_text_encoder, minilm_model_dir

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
