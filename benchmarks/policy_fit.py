"""Policy fit speed: the default network (``ModelConfig()``) fitted to one synthetic scene, as in
``tests/test_policy.py::test_net_fits_one_synthetic_sample``: wall time of the 40 AdamW steps and of the
prediction, and how well it fitted. Prints one JSON line.

    python benchmarks/policy_fit.py [--steps 40] [--threads 1]

Other jobs may share the machine: the 1-minute load average is reported with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install
from tgm.config import ModelConfig
from tgm.model.batch import collate, make_sample
from tgm.model.policy import TGMPolicyNet


def _scene(rng, target, n_table=3000, n_cube=400):
    """A grey table with a red cube at the target and a blue distractor cube."""
    table = np.c_[rng.uniform(-0.3, 0.5, n_table), rng.uniform(-0.4, 0.4, n_table), np.zeros(n_table)]

    def cube(x, y, h=0.04):
        return np.array([x, y, h / 2]) + rng.uniform(-h / 2, h / 2, (n_cube, 3))

    pts = np.concatenate([table, cube(target[0], target[1]), cube(-0.1, 0.2)]).astype(np.float32)
    rgb = np.concatenate([np.full((n_table, 3), 90), np.tile([200, 30, 30], (n_cube, 1)),
                          np.tile([30, 30, 200], (n_cube, 1))]).astype(np.uint8)
    return pts, rgb


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rng = np.random.default_rng(0)
    target = np.array([0.15, -0.1, 0.04], np.float32)
    pts, rgb = _scene(rng, target)
    cfg = ModelConfig()
    emb = rng.normal(size=(1 + 4, cfg.text_dim)).astype(np.float32)
    s = make_sample(pts, rgb, "pick the red cube", [*target, 0.0, 0.0, 0.5, 0.0, 0.0], embedding=emb)
    torch.manual_seed(0)
    net = TGMPolicyNet(cfg)
    opt = torch.optim.AdamW(net.parameters(), 2e-3)
    batch = collate([s])
    losses = []
    t0 = time.perf_counter()
    for _ in range(a.steps):
        loss, _ = net.loss(batch, torch.Generator().manual_seed(len(losses)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    t_fit = time.perf_counter() - t0
    t1 = time.perf_counter()
    act = net.predict(pts, rgb, emb)
    t_predict = time.perf_counter() - t1
    print(json.dumps({
        "benchmark": "policy_fit", "steps": a.steps, "threads": a.threads,
        "fit_wall_s": round(t_fit, 3), "ms_per_step": round(1000 * t_fit / max(1, a.steps), 2),
        "predict_ms": round(1000 * t_predict, 2), "total_wall_s": round(t_fit + t_predict, 3),
        "loss_first": round(losses[0], 5), "loss_last5_mean": round(float(np.mean(losses[-5:])), 5),
        "position_error_m": round(float(np.linalg.norm(act[:3] - target)), 5),
        "load_avg_1min": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
