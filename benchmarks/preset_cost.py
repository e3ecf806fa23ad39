"""What each preset costs: training steps, evaluation episodes, and the projected hours from measured times.

    python benchmarks/preset_cost.py [--presets smoke quick study standard paper] [--steps 3] [--episodes 1]
                                     [--threads 1] [--device cpu]

Prints ONE JSON line. Per preset (a study of the six variants of Tables I-III, ``train.seeds`` policies each):
``train_steps`` (per policy and in all), ``episodes`` per policy (the RLBench-style and COLOSSEUM-style suites'
plans, ``tgm.evaluate.plan.plan_episodes``, plus the in-training checks' episodes), and hours projected from times
measured here, briefly: ``step_s``, the trainer's own step (``tgm.train.loop.Trainer.step`` with its data
pipeline) on the preset's network and batch over synthetic clouds of ``replay.max_points`` points, median of
``--steps`` after one warm-up; ``episode_s``, a closed-loop episode on the preset's first task (``measure_episode``: the expert's episode
with the cameras rendered at every action, plus the network's fusion and prediction per action). Hours are for one core (``threads``);
evaluation divides by its ``eval.workers`` processes where the machine has that many cores (``eval_hours_parallel``).
GPU hours are given only from a GPU step measured on this machine (``--device cuda``); none is projected
from a CPU figure. Demo generation and replay building are not counted. The machine's 1-minute load average
is reported: on a shared machine the times are upper bounds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def episode_counts(cfg) -> dict:
    """Evaluation episodes of one policy per suite (the flow's plans), and the in-training checks' episodes."""
    from tgm.evaluate.plan import plan_episodes, resolve_settings

    ev, tasks = cfg.eval, cfg.eval.tasks or cfg.demos.tasks
    rl, _ = plan_episodes("rlbench", tasks, resolve_settings("rlbench"), ev.episodes, ev.repeats)
    col, _ = plan_episodes("colosseum", tasks, resolve_settings("colosseum", ev.perturbations),
                           ev.colosseum_episodes or ev.episodes, ev.repeats)
    tc = cfg.train
    checks = (tc.steps // tc.success_check_every) if tc.success_check_every else 0
    return {"rlbench": len(rl), "colosseum": len(col),
            "in_training_checks": checks * len(tasks) * tc.success_check_episodes * 2}     # train + val seeds


def measure_step(cfg, device: str, steps: int) -> float:
    """Median seconds of the trainer's step on synthetic samples (``train_throughput``'s clouds)."""
    import numpy as np
    import torch
    from train_throughput import _synthetic_samples

    from tgm.train.data import StepBatches, to_device
    from tgm.train.loop import Trainer

    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, None, tmp, progress=False, device=device)
        trainer.build_model(text_dim=384)
        samples = _synthetic_samples(max(16, cfg.train.batch_size), cfg.replay.max_points, cfg.model.text_tokens)
        data = StepBatches(samples, cfg.augment, seed=0)
        rng = np.random.default_rng(0)
        times = []
        for i in range(steps + 1):
            t0 = time.perf_counter()
            batch = data[(i, rng.integers(0, len(samples), cfg.train.batch_size))]
            batch.pop("step"), batch.pop("mixup_counts")
            trainer.step(to_device(batch, trainer.device), i, detailed=i % 10 == 0)
            if trainer.device.type == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])


def measure_episode(cfg, episodes: int) -> tuple[float, float, float]:
    """(episode seconds, simulation seconds, network seconds) of an episode of ``cfg``'s first task: the scripted
    expert's episode with the cameras rendered at every action (what a network policy is given), plus, per action,
    the fusion and prediction of the preset's network (untrained: its own episodes end early and would
    understate the cost). Medians over ``episodes``."""
    import numpy as np
    import torch

    from tgm.evaluate.policies import OraclePolicy
    from tgm.evaluate.rollout import run_episode
    from tgm.model.policy import CheckpointPolicy, TGMPolicyNet
    from tgm.sim.env import TgmEnv, env_options
    from tgm.sim.seeds import val_seed

    torch.manual_seed(0)
    task = (cfg.eval.tasks or cfg.demos.tasks)[0]
    env = TgmEnv(task, **env_options(cfg.sim))
    net = TGMPolicyNet(cfg.model, text_dim=384).eval()
    emb = {"x": np.random.default_rng(0).standard_normal((1 + cfg.model.text_tokens, 384)).astype(np.float32)}
    policy = CheckpointPolicy(net, emb, max_points=cfg.replay.max_points)
    try:
        sim, per_action, n_actions = [], [], []
        for i in range(episodes):
            t0 = time.perf_counter()
            rec = run_episode(env, OraclePolicy(), val_seed(0, i), max_actions=cfg.eval.max_actions, render=True)
            sim.append(time.perf_counter() - t0)
            n_actions.append(max(1, int(rec["n_actions"])))
            obs = env.stack(env.observe())            # the rollout's observation layout
            policy.reset({"seed": i})
            t0 = time.perf_counter()
            policy.act(obs, "x")
            per_action.append(time.perf_counter() - t0)
    finally:
        env.close()
    sim_s = statistics.median(sim)
    net_s = statistics.median(n_actions) * (statistics.median(per_action) if per_action else 0.0)
    return sim_s + net_s, sim_s, net_s


def cost(preset: str, device: str, steps: int, episodes: int) -> dict:
    from tgm.config import MODEL_VARIANTS, load_config

    cfg = load_config(preset, "full", [f"train.device={device}"])
    tc, ev = cfg.train, cfg.eval
    policies = len(MODEL_VARIANTS) * len(tc.seeds or [tc.seed])
    eps = episode_counts(cfg)
    step_s = measure_step(cfg, device, steps)
    episode_s, sim_s, net_s = measure_episode(cfg, episodes)
    per_policy_eval = eps["rlbench"] + eps["colosseum"]
    train_h = policies * tc.steps * step_s / 3600
    check_h = policies * eps["in_training_checks"] * episode_s / 3600
    eval_h = policies * per_policy_eval * episode_s / 3600
    parallel = max(1, min(ev.workers, os.cpu_count() or 1))
    out = {"preset": preset, "device": device, "policies": policies, "train_steps_per_policy": tc.steps,
           "train_steps": policies * tc.steps, "batch_size": tc.batch_size,
           "episodes_per_policy": {**eps, "evaluation": per_policy_eval},
           "episodes": policies * (per_policy_eval + eps["in_training_checks"]),
           "step_s": round(step_s, 3), "episode_s": round(episode_s, 2), "episode_sim_s": round(sim_s, 2),
           "episode_network_s": round(net_s, 2), "max_actions": ev.max_actions,
           "train_hours": round(train_h, 2), "check_hours": round(check_h, 2), "eval_hours": round(eval_h, 2),
           "eval_workers": parallel, "eval_hours_parallel": round(eval_h / parallel, 2),
           "total_hours": round(train_h + check_h + eval_h / parallel, 2)}
    if device == "cpu":
        out["gpu"] = "not measured: no GPU step was measured on this machine"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["smoke", "quick", "study", "standard", "paper"])
    ap.add_argument("--steps", type=int, default=3, help="timed training steps per preset (after one warm-up)")
    ap.add_argument("--episodes", type=int, default=1, help="timed episodes per preset")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    a = ap.parse_args()
    import torch

    torch.set_num_threads(a.threads)
    rows = [cost(p, a.device, a.steps, a.episodes) for p in a.presets]
    print(json.dumps({"benchmark": "preset_cost", "threads": a.threads, "cpu_count": os.cpu_count(),
                      "load_avg_1m": round(os.getloadavg()[0], 2), "presets": rows}))


if __name__ == "__main__":
    main()
