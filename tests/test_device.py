"""Device bugs caught on a CPU-only machine: the network on the ``meta`` device (tensors with shapes and no data).

Any CPU tensor mixed into a meta computation raises "Tensor on device cpu is not on the expected device meta!",
and any host sync (``.item()``, ``bool()`` of a tensor) raises too, so a step that runs on meta builds every
tensor on the network's device and never waits on it: what a CUDA run needs. Copying a result back to the host
is the one thing meta cannot do ("Cannot copy out of meta tensor"): inference and the in-training check are
checked to get that far, i.e. to run the whole network on its device first.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tgm.config import ModelConfig, load_config
from tgm.model.batch import collate, make_sample
from tgm.model.policy import TGMPolicyNet

META = torch.device("meta")
EMB = np.random.default_rng(0).normal(size=(1 + 4, 384)).astype(np.float32)
COPY_OUT = "Cannot copy out of meta tensor"


def _model_cfg(**kw) -> ModelConfig:
    return ModelConfig(widths=[8, 16, 32], render={"image_size": 16, "stage2_image_size": 16}, **kw)


def _sample(rng, target=(0.1, 0.0, 0.04), instruction="x", **kw):
    pts = rng.uniform([-0.3, -0.3, 0.0], [0.3, 0.3, 0.3], size=(400, 3)).astype(np.float32)
    rgb = rng.integers(0, 255, size=(400, 3), dtype=np.uint8)
    return make_sample(pts, rgb, instruction, [*target, 0, 0, 0, 1, 0], embedding=EMB, **kw)


def _copied_out_by(excinfo) -> str:
    """The tgm function in which a meta tensor was copied to the host (the innermost tgm frame)."""
    frames = [e for e in excinfo.traceback if "/tgm/" in str(e.path)]
    return frames[-1].name


def _on(batch: dict, device) -> dict:
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}


@pytest.mark.parametrize("coarse_to_fine", [True, False])
def test_loss_and_backward_run_on_the_networks_device(coarse_to_fine):
    rng = np.random.default_rng(0)
    net = TGMPolicyNet(_model_cfg(coarse_to_fine=coarse_to_fine)).to(META)
    batch = _on(collate([_sample(rng), _sample(rng, extra_targets=np.array([[0.0, 0.1, 0.05]], np.float32))]),
                META)
    # the stage-2 crop noise drawn from a CPU generator (the same draws on every device), then moved
    loss, metrics = net.loss(batch, generator=torch.Generator().manual_seed(0), detailed=True)
    assert loss.device == META and all(v.device == META for v in metrics.values())
    loss.backward()
    assert all(p.grad is None or p.grad.device == META for p in net.parameters())


def test_a_training_step_runs_on_the_device_without_a_host_sync(tmp_path):
    """The trainer's step (DataLoader item, loss, backward, clipping, the fused optimizer's on-device skip of a bad
    step, the weight average, the running metrics) on meta: any host sync would raise."""
    from tgm.train.data import StepBatches, StepIndices, to_device
    from tgm.train.loop import Trainer

    cfg = load_config("smoke", "full", ["train.ema_decay=0.5"])
    trainer = Trainer(cfg, None, tmp_path, progress=False, device="meta")
    trainer.build_model(text_dim=EMB.shape[-1])
    assert trainer.fused_skip
    # torch's fused AdamW refuses meta parameters only where it allocates its state lazily (a device list); its
    # kernel runs on meta, so the state is allocated here as the first step would
    for group in trainer.opt.param_groups:
        for p in group["params"]:
            trainer.opt.state[p] = {"step": torch.zeros((), device=META), "exp_avg": torch.zeros_like(p),
                                    "exp_avg_sq": torch.zeros_like(p)}
    rng = np.random.default_rng(1)
    samples = [_sample(rng, task="a", step=0), _sample(rng, task="a", step=0),
               _sample(rng, instruction="y", task="b", step=0)]

    class Fixed:                      # the replay sampler's interface: the same three samples every step
        def next_batch(self):
            return np.array([0, 1, 2, 0, 1, 2, 0, 1])

        def state_dict(self):
            return {}

    item = next(iter(StepIndices(Fixed(), 1, 2)))
    host = StepBatches(samples, cfg.augment, seed=0)[item]
    assert host.pop("step") == 1 and host.pop("mixup_counts")["samples"] == 8
    metrics = trainer.step(to_device(host, META), step=1, detailed=False)
    assert metrics["loss"].device == META and trainer.running["loss"].device == META
    assert trainer.bad.device == META and trainer.ema_pairs[0][0].device == META
    assert trainer.opt.state[next(iter(trainer.net.parameters()))]["exp_avg"].device == META


def test_inference_builds_its_inputs_on_the_networks_device():
    rng = np.random.default_rng(2)
    net = TGMPolicyNet(_model_cfg()).to(META).eval()
    s = _sample(rng)
    batch = _on(collate([s, s]), META)
    actions = net.predict_batch(batch)
    assert actions.shape == (2, 8) and actions.device == META
    # the whole forward pass runs on meta; only the copy of the action back to the host cannot
    with pytest.raises(NotImplementedError, match=COPY_OUT) as e:
        net.predict(s["points"], s["rgb"], EMB)
    assert _copied_out_by(e) == "predict_many"      # the action's copy back, nothing before it


@pytest.mark.integration
def test_the_in_training_check_feeds_the_network_on_its_device():
    """The closed-loop check (a PyBullet episode) renders, fuses and predicts with the network where it lives."""
    from tgm.train.closed_loop import ClosedLoopCheck

    cfg = load_config("smoke", "full", ["train.success_check_episodes=1", "train.success_check_max_actions=1",
                                        "sim.image_size=48"])
    net = TGMPolicyNet(cfg.model).to(META)
    emb = {t: np.zeros((1 + cfg.model.text_tokens, cfg.model.text_dim), np.float32)
           for t in __import__("tgm.sim.tasks", fromlist=["x"]).task_instructions(["meat_off_grill"])}
    check = ClosedLoopCheck(cfg, {"meat_off_grill": [{"seed": 0, "variation": 0}]}, emb, splits=("train",))
    with pytest.raises(NotImplementedError, match=COPY_OUT) as e:
        check(net, 1)
    assert _copied_out_by(e) == "predict_many"      # the action's copy back, nothing before it
    assert net.training                           # the check leaves the network in the mode it found it in
