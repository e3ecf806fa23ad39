"""Data-parallel training on torch.distributed with the gloo backend and two CPU processes (the stage spawns
them): the weights of one process at the same global batch, exact resume, rank 0 alone writing, and a dead rank
failing the stage with a clear error."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import threading
import time

import pytest
import torch
from safetensors.torch import load_file

from tgm.config import load_config
from tgm.data.demos import generate_demos
from tgm.data.replay.build import build_replay
from tgm.train.distributed import RankFailed
from tgm.train.loop import train_policy

pytestmark = pytest.mark.integration
TINY = ["train.batch_size=4", "train.warmup_steps=1", "replay.max_points=1024", "sim.image_size=48",
        "train.success_check_every=0"]


@pytest.fixture(scope="module")
def replay_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp")
    generate_demos(["stack_blocks"], 2, root / "demos", workers=1, image_size=48, progress=False)
    build_replay(root / "demos", load_config("smoke", "full", TINY).replay, root / "replay")
    return root / "replay"


def _train(cfg, replay_dir, out, **kw):
    """A training of the tests' replay; the runs share one instruction-feature cache (no text encoder per run)."""
    return train_policy(cfg, replay_dir, out, progress=False, text_cache=replay_dir.parent / "text.safetensors", **kw)


def _weights(run):
    return load_file(str(run / "policy" / "model.safetensors"))


BASE = [*TINY, "train.steps=4", "train.checkpoint_every=2", "train.ema_decay=0.5"]


@pytest.fixture(scope="module")
def runs(replay_dir, tmp_path_factory):
    """One process and two ranks, the same global batch of 4."""
    root = tmp_path_factory.mktemp("runs")
    one = _train(load_config("smoke", "full", BASE), replay_dir, root / "one")
    two = _train(load_config("smoke", "full", [*BASE, "train.devices=2"]), replay_dir, root / "two")
    return root, one, two


def test_two_ranks_follow_one_process_at_the_same_global_batch(runs):
    tmp_path, one, two = runs
    assert one["devices"] == 1 and two["devices"] == 2 and two["steps"] == 4
    a, b = _weights(tmp_path / "one"), _weights(tmp_path / "two")
    assert a.keys() == b.keys()
    # Adam divides by the gradient's own scale, so a parameter whose true gradient is zero (the attention's key
    # bias) moves by rounding noise, up to lr per step in either run: the bound is 1% of 4 steps at lr 1e-3, and
    # the typical parameter agrees far closer
    diffs = {k: float((a[k] - b[k]).abs().max()) for k in a}
    assert max(diffs.values()) < 4e-5, max(diffs.items(), key=lambda kv: kv[1])
    assert sorted(diffs.values())[len(diffs) // 2] < 2e-6
    # training moved the weights far more than that (the comparison is not of two untouched initialisations)
    from tgm.train.checkpoint import load_checkpoint

    ckpt = tmp_path / "one" / "checkpoints"
    mid, end = (load_checkpoint(ckpt / f"step_00000{i}.safetensors")["model_state"] for i in (2, 4))
    moved = sorted(float((mid[k] - end[k]).abs().max()) for k in a)
    assert moved[len(moved) // 2] > 100 * sorted(diffs.values())[len(diffs) // 2]
    live = load_checkpoint(tmp_path / "two" / "checkpoints")["model_state"]       # the live weights agree too
    assert max(float((live[k] - end[k]).abs().max()) for k in a) < 4e-5
    # the logged losses are the global batch's (the ranks' mean)
    for h1, h2 in zip(one["history"], two["history"]):
        assert h1["step"] == h2["step"] and abs(h1["loss"] - h2["loss"]) < 1e-3 * max(1.0, abs(h1["loss"]))
    assert one["mixup_rates"] == two["mixup_rates"]
    # rank 0 alone wrote: one manifest, one checkpoint series, one policy
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == sorted(p.name for p in (tmp_path / "one").iterdir())


def test_a_killed_data_parallel_run_resumes_exactly(replay_dir, runs, tmp_path):
    cfg = load_config("smoke", "full", [*BASE, "train.devices=2"])
    part = _train(cfg, replay_dir, tmp_path / "split", stop_after_step=2)
    assert part == {"complete": False, "step": 2}
    resumed = _train(cfg, replay_dir, tmp_path / "split")
    assert resumed["resumed_from_step"] == 2
    a, b = _weights(runs[0] / "two"), _weights(tmp_path / "split")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_a_dead_rank_fails_the_stage_with_a_clear_error(replay_dir, tmp_path):
    cfg = load_config("smoke", "full", [*TINY, "train.steps=2000", "train.checkpoint_every=2", "train.devices=2"])
    latest = tmp_path / "run" / "checkpoints" / "latest.json"
    killed = []

    def kill_a_rank():              # once training runs (a checkpoint exists), SIGKILL one rank's process
        deadline = time.time() + 600
        while time.time() < deadline and not latest.exists():
            time.sleep(0.2)
        ranks = [p for p in multiprocessing.active_children() if p.name.startswith("SpawnProcess")]
        if ranks:
            os.kill(ranks[-1].pid, signal.SIGKILL)
            killed.append(ranks[-1].pid)

    t = threading.Thread(target=kill_a_rank, daemon=True)
    t.start()
    with pytest.raises(RankFailed, match=r"rank \d of 2 .*(killed by signal SIGKILL|failed).*stage failed"):
        _train(cfg, replay_dir, tmp_path / "run")
    t.join(5)
    assert killed
    assert json.loads(latest.read_text())["step"] >= 2           # the last checkpoint is kept
    assert not (tmp_path / "run" / "manifest.json").exists()
