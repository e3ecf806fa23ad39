import pickle

import torch

from tgm.config import ModelConfig
from tgm.model.policy import TGMPolicyNet
from tgm.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint

torch.set_num_threads(1)


def _small_cfg():
    return ModelConfig(widths=[8, 16], render={"image_size": 16, "stage2_image_size": 16}, transformer_layers=2)


def test_checkpoint_round_trip_model_and_optimizer(tmp_path):
    cfg = _small_cfg()
    torch.manual_seed(0)
    net = TGMPolicyNet(cfg)
    opt = torch.optim.AdamW(net.parameters(), 1e-3)
    loss = sum(p.sum() for p in net.parameters())
    loss.backward()
    opt.step()
    save_checkpoint(tmp_path, 7, net, cfg.model_dump(mode="json"), opt, metrics={"loss": 1.5}, extra={"rng": [1, 2]})
    assert latest_checkpoint(tmp_path).name == "step_000007.safetensors"
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))  # atomic: no temporary left

    torch.manual_seed(1)
    cfg2 = ModelConfig.model_validate(load_checkpoint(tmp_path)["config"])
    net2 = TGMPolicyNet(cfg2)
    opt2 = torch.optim.AdamW(net2.parameters(), 1e-3)
    meta = load_checkpoint(tmp_path, net2, opt2)
    assert meta["step"] == 7 and meta["metrics"] == {"loss": 1.5} and meta["extra"] == {"rng": [1, 2]}
    for (k, a), (_, b) in zip(net.state_dict().items(), net2.state_dict().items()):
        assert torch.equal(a, b), k
    s1, s2 = opt.state_dict(), opt2.state_dict()
    assert s1["param_groups"] == s2["param_groups"]
    for pid in s1["state"]:
        for key, v in s1["state"][pid].items():
            assert torch.equal(torch.as_tensor(v), torch.as_tensor(s2["state"][pid][key]))


def test_loading_never_unpickles(tmp_path, monkeypatch):
    net = TGMPolicyNet(_small_cfg())
    save_checkpoint(tmp_path, 1, net, {})

    def refuse(*a, **k):
        raise AssertionError("checkpoint loading unpickled something")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(torch, "load", refuse)
    load_checkpoint(tmp_path, TGMPolicyNet(_small_cfg()))


def test_latest_points_at_the_newest_complete_checkpoint(tmp_path):
    net = TGMPolicyNet(_small_cfg())
    save_checkpoint(tmp_path, 1, net, {})
    save_checkpoint(tmp_path, 2, net, {})
    assert load_checkpoint(tmp_path)["step"] == 2
    (tmp_path / "step_000002.json").unlink()     # a pair broken after the fact is not "complete"
    assert latest_checkpoint(tmp_path) is None
