"""Translation (cm) and circular rotation (deg) errors of a trained network, median and 90th percentile, on
training samples and on held-out validation keyframes (``tgm.evaluate.keyframes``), for the training manifest
(``action_errors``) and its MLflow run."""

from __future__ import annotations

import numpy as np

TRAIN_SAMPLES = 64     # replay samples (un-augmented) drawn for the training-side errors
VAL_EPISODES = 3       # validation seeds per task (at least; more when the run's checks use more)


def action_error_metrics(net, cfg, samples: list[dict], embedding: dict, seed: int = 0) -> dict[str, float]:
    """``train_*`` on replay samples, ``val_*`` on validation keyframes (only for runs with closed-loop checks,
    which already pay for a simulator)."""
    from tgm.evaluate.keyframes import action_errors, predict_samples, summary, validation_keyframes, with_embeddings
    from tgm.sim.env import env_options

    rng = np.random.default_rng(seed)
    pick = [samples[int(i)] for i in rng.choice(len(samples), min(TRAIN_SAMPLES, len(samples)), replace=False)]
    out = summary(action_errors(predict_samples(net, pick), [s["action"] for s in pick]), "train_")
    if cfg.train.success_check_every:
        tasks = sorted({s["task"] for s in samples})
        val = validation_keyframes(tasks, max(VAL_EPISODES, cfg.train.success_check_episodes),
                                   env_options(cfg.sim), cfg.replay.max_points)
        val = with_embeddings([s for s in val if s["instruction"] in embedding], lambda t: embedding[t])
        if val:
            out.update(summary(action_errors(predict_samples(net, val), [s["action"] for s in val]), "val_"))
    return out
