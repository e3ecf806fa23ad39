"""It must learn (issue 5): the smoke preset's ``full`` policy, trained on its 5 demos, succeeds closed loop on
at least 80% of its training seeds.

The whole pipeline as the CLI runs it: expert demos in PyBullet -> optimized replay -> ``train_policy`` with the
smoke preset (mixup, SE(3), two colour streams, coarse to fine) -> the checkpoint loaded back as the evaluator
loads it -> episodes on the demos' own seeds in the simulator. It can fail: an untrained or broken policy
succeeds on none of them. Budget: a few minutes on one CPU core (measured in the note of issue 5).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pybullet")

MIN_TRAIN_SEED_SUCCESS = 0.8


def _success_on_seeds(policy_dir, task: str, seeds) -> list[dict]:
    from tgm.evaluate.rollout import run_episode
    from tgm.model.policy import load_checkpoint_policy
    from tgm.sim.env import TgmEnv

    policy = load_checkpoint_policy(policy_dir)
    env = TgmEnv(task, image_size=128)
    try:
        return [run_episode(env, policy, int(s), max_actions=25) for s in seeds]
    finally:
        env.close()


def test_smoke_full_learns_its_training_seeds(tmp_path):
    import torch

    from tgm.config import load_config
    from tgm.data.demos import generate_demos
    from tgm.data.replay.build import build_replay
    from tgm.train.loop import train_policy

    torch.manual_seed(0)
    cfg = load_config("smoke", "full")
    (task,) = cfg.demos.tasks
    n = cfg.demos.episodes_per_task
    demos = tmp_path / "demos"
    generate_demos([task], n, demos, seed=cfg.demos.seed, workers=cfg.demos.workers,
                   image_size=cfg.sim.image_size, progress=False)
    replay = tmp_path / "replay"
    build_replay(demos, cfg.replay, replay)
    manifest = train_policy(cfg, replay, tmp_path / "train", progress=False)
    assert manifest["complete"] and manifest["steps"] == cfg.train.steps

    from tgm.data.episodes import EpisodeStore

    seeds = sorted(int(e["seed"]) for e in EpisodeStore(demos).read_index()["episodes"].values())
    assert len(seeds) == n
    records = _success_on_seeds(tmp_path / "train" / "policy", task, seeds)
    rate = float(np.mean([r["success"] for r in records]))
    causes = [(r["seed"], r["failure_cause"], r["n_actions"]) for r in records]
    assert rate >= MIN_TRAIN_SEED_SUCCESS, (
        f"{task}: {rate:.0%} success on the {n} training seeds after {cfg.train.steps} steps "
        f"(want >= {MIN_TRAIN_SEED_SUCCESS:.0%}); (seed, failure, actions): {causes}; "
        f"final metrics {manifest['final_metrics']}")


def test_proprio_features_and_collate():
    from tgm.model.batch import (
        PROPRIO_DIM,
        PROPRIO_STEPS,
        collate,
        make_sample,
        proprio_features,
    )

    f = proprio_features(1.0, 2)
    assert f.shape == (PROPRIO_DIM,) and f[0] == 1.0 and f[1 + 2] == 1.0 and f.sum() == 2.0
    assert proprio_features(0.0, 99)[1 + PROPRIO_STEPS - 1] == 1.0          # clipped to the last slot
    assert not proprio_features(None, None).any()                           # unknown state: zeros
    pts = np.zeros((4, 3), np.float32)
    rgb = np.zeros((4, 3), np.uint8)
    s = make_sample(pts, rgb, "x", np.zeros(8, np.float32), gripper_open=0.0, step=1)
    s["embedding"] = np.zeros(384, np.float32)
    batch = collate([s, {**s, "gripper_open": 1.0}])
    assert batch["proprio"].shape == (2, PROPRIO_DIM)
    assert batch["proprio"][:, 0].tolist() == [0.0, 1.0]
