"""Training throughput: samples per second and peak memory of the training step, per preset's model config.

    python benchmarks/train_throughput.py [--presets quick standard] [--configs full wo_cib 'full@model.x=y,...']
                                          [--rounds 1] [--steps 20] [--warmup 3] [--device cpu] [--replay R]
                                          [--threads 1]

    python benchmarks/train_throughput.py --loop --replay R [--presets quick] [--workers 0 2] [--ref CHECKOUT]
                                          [--rounds 3] [--steps 30] [--warmup 5]

Prints ONE JSON line. ``--configs`` names the variants to measure (default: full), each optionally with overrides
after ``@`` (comma-separated ``section.key=value``), so a design and its alternative run side by side in one call:
``--configs full 'full@model.stream_fusion=stem' wo_cib``. ``--rounds`` repeats the whole list (interleaved, so a
change of the machine's load hits every config alike) and ``summary`` gives each config's median over the rounds.
Each (preset, config, device, round) is measured in its own spawned process, so its peak resident memory
(``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of that process: the model, the optimizer, the samples in memory
and the autograd graph; on a GPU also ``torch.cuda.max_memory_allocated``) is its own. A step is the whole
training step of ``tgm.train.loop``: cyclic sampler, task-guided mixup + SE(3) per sample, collate, both stages'
rendering, forward, backward, AdamW. Samples come from ``--replay`` when given, otherwise from synthetic clouds
of ``replay.max_points`` points in two instructions (so cross-task mixup has partners). Other jobs may share the
machine: the 1-minute load average is reported with every figure, and the step's CPU time besides its wall time.

``--loop`` times the training loop itself (``tgm.train.loop.train_policy`` on ``--replay``: its data path, step,
logging) per step, through the one hook every version of the loop has, the in-training check called after each
step; ``--ref CHECKOUT`` runs the same measurement on another source checkout's ``tgm`` (``PYTHONPATH``), in
interleaved rounds, so the two loops are compared side by side on the same machine state. ``--workers``: the
DataLoader worker counts to measure (``train.workers``; the reference has none).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import re
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _text_features(rng, tokens: int):
    """Stand-in instruction features [1 + tokens, 384]: a pooled row and ten real token rows, the rest padding."""
    import numpy as np

    f = np.zeros((1 + tokens, 384), np.float32)
    f[:1 + min(tokens, 10)] = rng.standard_normal((1 + min(tokens, 10), 384))
    return f


def _synthetic_samples(n: int, points: int, tokens: int, seed: int = 0) -> list[dict]:
    import numpy as np

    from tgm.core.bounds import SCENE_BOUNDS
    from tgm.model.batch import make_sample

    rng = np.random.default_rng(seed)
    lo, hi = np.array(SCENE_BOUNDS[:3]), np.array(SCENE_BOUNDS[3:])
    out = []
    for i in range(n):
        pts = rng.uniform(lo, hi, (points, 3)).astype(np.float32)
        pts[: points // 2, 2] = rng.uniform(0.0, 0.01, points // 2)          # half the points on the table
        rgb = rng.integers(0, 256, (points, 3), dtype=np.uint8)
        target = rng.uniform([-0.2, -0.3, 0.0], [0.4, 0.3, 0.3])
        action = np.r_[target, rng.uniform(-3.1, 3.1, 3), float(i % 2), 0.0].astype(np.float32)
        s = make_sample(pts, rgb, f"instruction {i % 2}", action, f"task{i % 2}", kind="keyframe",
                        episode=i // 4, frame=i % 4)
        s["embedding"] = _text_features(rng, tokens)
        out.append(s)
    return out


def replay_samples(replay: str, cfg, batch_size: int):
    """A replay's samples with random instruction features (one per instruction) and the training sampler
    ``cfg.train`` configures: ``(samples, sampler)``."""
    import numpy as np

    from tgm.data.replay.reader import ReplayBuffer
    from tgm.train.loop import load_samples

    buf = ReplayBuffer(replay)
    samples = load_samples(buf)
    rng0 = np.random.default_rng(0)
    emb = {t: _text_features(rng0, cfg.model.text_tokens) for t in sorted({s["instruction"] for s in samples})}
    for s in samples:
        s["embedding"] = emb[s["instruction"]]
    tc = cfg.train
    return samples, buf.sampler(batch_size, seed=0, task_balance=tc.task_balance, keyframe_period=tc.keyframe_period,
                                demo_aug_period=tc.demo_aug_period)


def _parse_config(spec: str) -> tuple[str, list[str]]:
    variant, _, rest = spec.partition("@")
    return variant, [o for o in re.split(r",(?![^\[]*\])", rest) if o]     # commas inside [...] are the value's


def _measure(preset: str, spec: str, device: str, steps: int, warmup: int, replay: str | None, threads: int,
             q) -> None:
    import numpy as np
    import torch

    from tgm.augment.mixup import MixupPool
    from tgm.augment.pipeline import augment_for_training
    from tgm.config import load_config
    from tgm.model.batch import collate
    from tgm.model.policy import TGMPolicyNet
    from tgm.train.loop import _optimizer

    torch.set_num_threads(threads)
    variant, overrides = _parse_config(spec)
    cfg = load_config(preset, variant, overrides)
    bs = cfg.train.batch_size
    if replay:
        samples, order = replay_samples(replay, cfg, bs)
        next_batch = order.next_batch
    else:
        samples = _synthetic_samples(64, cfg.replay.max_points, cfg.model.text_tokens)
        rs = np.random.default_rng(1)
        next_batch = lambda: rs.integers(0, len(samples), bs)  # noqa: E731
    dev = torch.device(device)
    net = TGMPolicyNet(cfg.model, text_dim=384).to(dev)
    opt = _optimizer(net, cfg.train)
    pool = MixupPool(samples, np.random.default_rng(0))
    use_amp = dev.type == "cuda"

    def step(i: int) -> None:
        rng = np.random.default_rng([0, i])
        pool.rng = rng
        batch = collate([augment_for_training(pool, int(j), cfg.augment, rng) for j in next_batch()])
        batch = {k: (v.to(dev) if torch.is_tensor(v) else v) for k, v in batch.items()}
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=use_amp):
            loss, _ = net.loss(batch, detailed=i % 10 == 0)      # as tgm.train.loop: metrics every 10th step
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.train.grad_clip)
        opt.step()

    for i in range(warmup):
        step(i)
    if dev.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(warmup, warmup + steps):
        step(i)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    r = cfg.model.render
    out = {"preset": preset, "config": spec, "variant": variant, "overrides": overrides,
           "color_stream": cfg.model.color_stream, "stream_fusion": cfg.model.stream_fusion,
           "device": device, "threads": threads, "batch_size": bs, "steps": steps,
           "image_size": r.image_size, "stage2_image_size": r.stage2_image_size, "widths": cfg.model.widths,
           "stem_stride": cfg.model.stem_stride, "max_points": cfg.replay.max_points,
           "parameters": sum(p.numel() for p in net.parameters()),
           "samples": "replay" if replay else "synthetic",
           "samples_per_s": round(steps * bs / wall, 2), "step_s": round(wall / steps, 4),
           "step_cpu_s": round(cpu / steps, 4),
           # what the step's CPU time allows with a core to itself (meaningful for threads=1 on the CPU)
           "cpu_bound_samples_per_s": round(steps * bs / max(cpu, 1e-9), 2),
           "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
           "load_avg_1m": round(os.getloadavg()[0], 2)}
    if dev.type == "cuda":
        out["peak_cuda_mib"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
        out["gpu"] = torch.cuda.get_device_name()
    q.put(out)


def _loop_worker(spec: dict) -> None:
    """One timed training run (in its own process, on whatever ``tgm`` the PYTHONPATH gives)."""
    import tempfile

    import tgm
    from tgm.config import load_config
    from tgm.train.loop import train_policy

    stamps = []

    def hook(net, step):                    # called after each step: the loop's clock
        stamps.append(time.perf_counter())
        return {"tasks": {}, "variations": {}}

    n = spec["warmup"] + spec["steps"] + 1
    over = [f"train.steps={n}", f"train.checkpoint_every={n}", "train.success_check_every=1",
            f"train.threads={spec['threads']}", *spec["overrides"]]
    cfg = load_config(spec["preset"], "full", over)
    with tempfile.TemporaryDirectory() as tmp:
        train_policy(cfg, spec["replay"], Path(tmp) / "run", progress=False, success_check=hook,
                     text_cache=spec["text_cache"])
    t = stamps[spec["warmup"]:spec["warmup"] + spec["steps"] + 1]   # the last step (checkpoint, policy) is not timed
    wall = t[-1] - t[0]
    bs = cfg.train.batch_size
    print(json.dumps({"tgm": str(Path(tgm.__file__).parent.parent), "preset": spec["preset"],
                      "overrides": spec["overrides"], "batch_size": bs, "steps": len(t) - 1,
                      "samples_per_s": round((len(t) - 1) * bs / wall, 3), "step_s": round(wall / (len(t) - 1), 4),
                      "load_avg_1m": round(os.getloadavg()[0], 2)}))


def _loop(a) -> None:
    import subprocess
    import tempfile

    here = str(Path(__file__).resolve().parent.parent)
    trees = [("this", here, [f"train.workers={w}" for w in a.workers])]
    if a.ref:
        trees.append(("ref", str(Path(a.ref).resolve()), [None]))
    cache = Path(tempfile.mkdtemp()) / "text.safetensors"
    results = []
    for r in range(a.rounds):
        for preset in a.presets:
            for name, tree, overrides in trees:
                for o in overrides:
                    spec = {"preset": preset, "replay": a.replay, "warmup": a.warmup, "steps": a.steps,
                            "threads": a.threads, "overrides": [o] if o else [], "text_cache": str(cache)}
                    env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": str(a.threads)}
                    out = subprocess.run([sys.executable, __file__, "--_loop-worker", json.dumps(spec)], env=env,
                                         capture_output=True, text=True, cwd=tree)
                    line = (out.stdout.strip().splitlines() or [""])[-1]
                    res = json.loads(line) if out.returncode == 0 else {"error": out.stderr[-2000:]}
                    results.append({"tree": name, "round": r, "preset": preset, "config": o or "-", **res})
    summary = []
    for preset in a.presets:
        for name, _, overrides in trees:
            for o in overrides:
                rs = [x for x in results if (x["tree"], x["preset"], x["config"]) == (name, preset, o or "-")
                      and "error" not in x]
                if rs:
                    summary.append({"tree": name, "preset": preset, "config": o or "-", "rounds": len(rs),
                                    "samples_per_s": round(statistics.median(x["samples_per_s"] for x in rs), 3),
                                    "step_s": round(statistics.median(x["step_s"] for x in rs), 4)})
    print(json.dumps({"benchmark": "train_throughput_loop", "summary": summary, "results": results}))


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--_loop-worker":
        sys.path.remove(str(Path(__file__).resolve().parent.parent))   # the tree PYTHONPATH names, not this one
        return _loop_worker(json.loads(sys.argv[2]))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["quick", "standard"])
    ap.add_argument("--configs", nargs="+", default=["full"],
                    help="variants, each optionally VARIANT@section.key=value,... (default: full)")
    ap.add_argument("--rounds", type=int, default=1, help="repeat the list this often, interleaved")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--device", nargs="+", default=None, help="default: cpu, plus cuda where available")
    ap.add_argument("--replay", default=None, help="a replay folder (default: synthetic clouds)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--loop", action="store_true", help="time train_policy's loop per step (needs --replay)")
    ap.add_argument("--workers", type=int, nargs="+", default=[0], help="--loop: train.workers values")
    ap.add_argument("--ref", default=None, help="--loop: another source checkout measured side by side")
    a = ap.parse_args()
    if a.loop:
        if not a.replay:
            ap.error("--loop needs --replay")
        return _loop(a)
    devices = a.device
    if devices is None:
        import torch

        devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    ctx = mp.get_context("spawn")
    results = []
    for r in range(a.rounds):
        for preset in a.presets:
            for spec in a.configs:
                for device in devices:
                    q = ctx.Queue()
                    p = ctx.Process(target=_measure,
                                    args=(preset, spec, device, a.steps, a.warmup, a.replay, a.threads, q))
                    p.start()
                    try:
                        results.append({**q.get(timeout=3600), "round": r})
                    except Exception as e:  # noqa: BLE001
                        results.append({"preset": preset, "config": spec, "device": device, "round": r,
                                        "error": f"{type(e).__name__}: {e}"})
                    p.join()
    summary = []
    for preset in a.presets:
        for spec in a.configs:
            for device in devices:
                rs = [x for x in results if (x["preset"], x["config"], x["device"]) == (preset, spec, device)
                      and "error" not in x]
                if rs:
                    summary.append({"preset": preset, "config": spec, "device": device, "rounds": len(rs),
                                    **{k: round(float(statistics.median(x[k] for x in rs)), 4)
                                       for k in ("samples_per_s", "cpu_bound_samples_per_s", "step_s",
                                                 "step_cpu_s")},
                                    "parameters": rs[0]["parameters"]})
    print(json.dumps({"benchmark": "train_throughput", "summary": summary, "results": results}))


if __name__ == "__main__":
    main()
