"""A training step's CPU time with the loss and renderer of an earlier commit against the working tree's, in ONE
process on the same batches (two identical nets, the arms alternating step by step), so a change of the machine's
speed hits both alike: for changes of ``grounding_loss`` (tgm/model/network.py) and ``render_views``
(tgm/model/render.py) that must leave the step's result alone and make it cheaper.

    python benchmarks/train_step_ab.py --replay R --ref COMMIT [--steps 100]

Quick's full model at quick's batch size, one thread, augmentation and collate outside the timing. Prints ONE JSON line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without install
sys.path.insert(0, str(ROOT / "benchmarks"))


def _module_at(commit: str, path: str, name: str, tmp: Path):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{path}"], check=True, capture_output=True,
                         text=True).stdout
    (tmp / f"{name}.py").write_text(src)
    spec = importlib.util.spec_from_file_location(name, tmp / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--replay", required=True)
    ap.add_argument("--ref", required=True, help="the commit whose grounding_loss and render_views are the reference")
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args(argv)
    import torch

    import tgm.model.network as network
    import tgm.model.policy as policy
    import tgm.model.render as render
    from tgm.augment.mixup import MixupPool
    from tgm.augment.pipeline import augment_for_training
    from tgm.config import load_config
    from tgm.model.batch import collate
    from tgm.train.loop import _optimizer
    from train_throughput import replay_samples

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        old_net = _module_at(args.ref, "tgm/model/network.py", "ref_network", Path(tmp))
        old_render = _module_at(args.ref, "tgm/model/render.py", "ref_render", Path(tmp))
    arms = {"ref": (old_net.grounding_loss, old_render.render_views),
            "tree": (network.grounding_loss, render.render_views)}
    cfg = load_config("quick", "full", [])
    tc = cfg.train
    samples, order = replay_samples(args.replay, cfg, tc.batch_size)
    pool = MixupPool(samples, np.random.default_rng(0))
    nets = {}
    for k in arms:
        torch.manual_seed(0)
        net = policy.TGMPolicyNet(cfg.model, text_dim=samples[0]["embedding"].shape[-1])
        nets[k] = (net, _optimizer(net, tc))
    cpu, losses, distinct = dict.fromkeys(arms, 0.0), {k: [] for k in arms}, []
    for i in range(args.steps + 3):
        rng = np.random.default_rng([0, i])
        pool.rng = rng
        batch = collate([augment_for_training(pool, int(j), cfg.augment, rng) for j in order.next_batch()])
        batch["stage2_rand"] = torch.from_numpy(rng.random((batch["batch_size"], 3), dtype=np.float32))  # one crop
        rgb = batch["rgb"].long()        # the grounding loss's distinct (sample, mask bit, colour) per point
        key = (batch["batch_index"].long() << 25) | (batch["semantic"].long() & 1) << 24 | \
            (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
        distinct.append((len(torch.unique(key)) / batch["batch_size"], len(key) / batch["batch_size"]))
        for k in (("ref", "tree") if i % 2 else ("tree", "ref")):
            policy.grounding_loss, policy.render_views = arms[k]
            net, opt = nets[k]
            t = time.process_time()
            loss, _ = net.loss(batch, detailed=i % 10 == 0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), tc.grad_clip)
            opt.step()
            if i >= 3:
                cpu[k] += time.process_time() - t
            if i == 0:
                losses[k].append(float(loss))
    out = {"benchmark": "train_step_ab", "ref": args.ref, "steps": args.steps,
           "step_cpu_s": {k: round(v / args.steps, 4) for k, v in cpu.items()},
           "tree_over_ref": round(cpu["tree"] / cpu["ref"], 3),
           "first_step_loss": {k: v[0] for k, v in losses.items()},
           "per_sample_distinct_colours": round(float(np.mean([d for d, _ in distinct])), 1),
           "per_sample_points": round(float(np.mean([n for _, n in distinct])), 1)}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
