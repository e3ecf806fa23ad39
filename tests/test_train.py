"""The training stage: exact resume, the divergence guard, checkpoints that never unpickle, and the in-training
closed-loop check that feeds the Scenario A/B/C diagnosis."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from tgm.config import load_config
from tgm.data.demos import generate_demos
from tgm.data.replay.build import build_replay
from tgm.train.loop import TrainingDiverged, train_policy

pytestmark = pytest.mark.integration
TINY = ["train.batch_size=2", "train.warmup_steps=1", "replay.max_points=1024", "sim.image_size=48"]


@pytest.fixture(scope="module")
def replay_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    generate_demos(["stack_blocks"], 2, root / "demos", workers=1, image_size=48, progress=False)
    cfg = load_config("smoke", "full", TINY)
    build_replay(root / "demos", cfg.replay, root / "replay")
    return root / "replay"


def _weights(run_dir):
    return load_file(str(run_dir / "policy" / "model.safetensors"))


@pytest.mark.parametrize("ema", [0.0, 0.5])
def test_killed_run_resumes_and_ends_with_the_same_weights(replay_dir, tmp_path, ema):
    cfg = load_config("smoke", "full", [*TINY, "train.steps=6", "train.checkpoint_every=3", f"train.ema_decay={ema}"])
    whole = train_policy(cfg, replay_dir, tmp_path / "whole", progress=False)
    part = train_policy(cfg, replay_dir, tmp_path / "split", progress=False, stop_after_step=3)
    assert part == {"complete": False, "step": 3}
    assert not (tmp_path / "split" / "policy").exists()
    resumed = train_policy(cfg, replay_dir, tmp_path / "split", progress=False)
    assert resumed["resumed_from_step"] == 3 and whole["resumed_from_step"] == 0
    # the measured mixup rates count the whole run, resumed parts included (one task: no cross-task partners)
    assert resumed["mixup_rates"] == whole["mixup_rates"] and whole["mixup_rates"]["samples"] == 12
    assert whole["mixup_rates"]["cross_task"] == 0.0
    a, b = _weights(tmp_path / "whole"), _weights(tmp_path / "split")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # the policy is the weight average when there is one, the last weights otherwise
    from tgm.train.checkpoint import load_checkpoint

    live = load_checkpoint(tmp_path / "whole" / "checkpoints")["model_state"]
    same = all(torch.equal(a[k], live[k]) for k in a)
    assert same == (ema == 0.0)


def test_divergence_stops_with_a_clear_message_and_keeps_the_last_good_checkpoint(replay_dir, tmp_path,
                                                                                   monkeypatch):
    from tgm.model.policy import TGMPolicyNet

    real = TGMPolicyNet.loss
    calls = {"n": 0}

    def poisoned(self, batch, generator=None, detailed=True):
        loss, metrics = real(self, batch, generator, detailed)
        calls["n"] += 1
        return (loss * float("nan") if calls["n"] > 2 else loss), metrics

    monkeypatch.setattr(TGMPolicyNet, "loss", poisoned)
    cfg = load_config("smoke", "full", [*TINY, "train.steps=10", "train.checkpoint_every=2"])
    with pytest.raises(TrainingDiverged, match="diverged at step .* last good checkpoint"):
        train_policy(cfg, replay_dir, tmp_path / "run", progress=False)
    latest = json.loads((tmp_path / "run" / "checkpoints" / "latest.json").read_text())
    assert latest["step"] == 2


def test_in_training_success_check_feeds_the_diagnosis(replay_dir, tmp_path):
    cfg = load_config("smoke", "full", [*TINY, "train.steps=4", "train.checkpoint_every=4",
                                        "train.success_check_every=2", "train.success_check_episodes=1",
                                        "eval.max_actions=3"])
    m = train_policy(cfg, replay_dir, tmp_path / "run", progress=False)
    assert [h["step"] for h in m["success_curve"]] == [2, 4]
    rates = m["success_curve"][0]["success"]["tasks"]
    assert set(rates) == {"stack_blocks"} and 0.0 <= rates["stack_blocks"] <= 1.0
    assert m["diagnosis"]["stack_blocks"]["scenario"] in ("insufficient_data", "healthy", "A", "B", "C")
    # the checks also run on validation seeds (never training or test ones), the same ones at every check
    from tgm.sim.seeds import split_of

    for h in m["success_curve"]:
        val = h["success"]["val"]
        assert set(val["tasks"]) == {"stack_blocks"} and 0.0 <= val["tasks"]["stack_blocks"] <= 1.0
        assert [split_of(x) for x in val["seeds"]["stack_blocks"]] == ["val"]
        assert h["success"]["episodes"] == 2 and h["success"]["seconds"] > 0
    assert m["success_curve"][0]["success"]["val"]["seeds"] == m["success_curve"][1]["success"]["val"]["seeds"]
    sc = m["success_checks"]
    assert sc["checks"] == 2 and sc["seconds_per_check"] > 0
    assert sc["diagnosis_table"][0]["task"] == "stack_blocks"


def test_policy_folder_is_safetensors_and_json_only(replay_dir, tmp_path):
    cfg = load_config("smoke", "full", [*TINY, "train.steps=2", "train.checkpoint_every=2"])
    train_policy(cfg, replay_dir, tmp_path / "run", progress=False)
    files = sorted(p.name for p in (tmp_path / "run" / "policy").iterdir())
    assert files == ["model.safetensors", "policy.json", "text.safetensors"]
    from tgm.model.policy import load_checkpoint_policy

    pol = load_checkpoint_policy(tmp_path / "run")
    obs = {"rgb": np.zeros((4, 48, 48, 3), np.uint8), "depth": np.ones((4, 48, 48), np.float32),
           "intrinsics": np.tile(np.eye(3, dtype=np.float32), (4, 1, 1)),
           "extrinsics": np.tile(np.eye(4, dtype=np.float32), (4, 1, 1))}
    pol.reset({"seed": 1})
    a = pol.act(obs, "stack 2 red blocks")
    assert len(a.to_array()) == 8
    # every instruction of the trained task travels with the policy: a test seed's paraphrase needs no encoder
    from tgm.sim.tasks import task_instructions

    assert set(task_instructions(["stack_blocks"])) <= set(pol.embeddings)
    pol.act(obs, task_instructions(["stack_blocks"])[-1])
    assert pol.text_encoder is None


def test_lamb_minimises_a_quadratic_and_checkpoints_like_adamw():
    from tgm.train.optim import Lamb

    torch.manual_seed(0)
    w = torch.nn.Parameter(torch.randn(16) * 3)
    opt = Lamb([w], lr=0.05)
    start = float((w ** 2).sum())
    for _ in range(200):
        opt.zero_grad()
        (w ** 2).sum().backward()
        opt.step()
    assert float((w ** 2).sum()) < 0.05 * start
    state = opt.state_dict()
    assert state["state"][0]["exp_avg"].shape == (16,)


def test_success_check_action_cap_defaults_to_the_evaluation_one():
    from tgm.train.closed_loop import ClosedLoopCheck

    cfg = load_config("smoke", "full", ["eval.max_actions=9", "train.success_check_max_actions=null"])
    assert ClosedLoopCheck(cfg, {}, {}).max_actions == 9
    cfg = load_config("smoke", "full", ["eval.max_actions=9", "train.success_check_max_actions=4"])
    assert ClosedLoopCheck(cfg, {}, {}).max_actions == 4
    with pytest.raises(ValueError, match="test seeds are for the reported tables"):
        ClosedLoopCheck(cfg, {}, {}, splits=("val", "test"))


def test_a_crashing_check_loses_no_training_and_runs_again_on_resume(replay_dir, tmp_path):
    """The step's checkpoint is written before its in-training check: a check that crashes (a device bug, a sim
    crash) costs no training, and the resumed run runs that check first."""
    cfg = load_config("smoke", "full", [*TINY, "train.steps=4", "train.checkpoint_every=2",
                                        "train.success_check_every=2"])

    def crash(net, step):
        raise RuntimeError("check crashed")

    with pytest.raises(RuntimeError, match="check crashed"):
        train_policy(cfg, replay_dir, tmp_path / "run", progress=False, success_check=crash)
    assert json.loads((tmp_path / "run" / "checkpoints" / "latest.json").read_text())["step"] == 2
    calls = []

    def check(net, step):
        calls.append(step)
        return {"tasks": {"stack_blocks": 0.5}, "variations": {}}

    m = train_policy(cfg, replay_dir, tmp_path / "run", progress=False, success_check=check)
    assert m["resumed_from_step"] == 2 and calls == [2, 4]
    assert [h["step"] for h in m["success_curve"]] == [2, 4]
