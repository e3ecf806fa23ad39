"""Evaluation throughput: oracle episodes per hour with 1 and 2 worker processes.

    python benchmarks/eval_throughput.py [--tasks stack_blocks] [--episodes-per-worker 16]

Prints ONE JSON line. ``rendered`` figures render the 4 cameras (128 px) for every observation, as a real
policy gets them (the oracle ignores them); ``unrendered`` figures skip rendering, which is legitimate only for
a policy that does not read observations (the oracle: ``render='auto'`` picks this for it). Wall time is the
whole ``evaluate()`` call: worker start-up (spawn, imports), episodes, the JSON-lines log and the summary.
The policy's own inference time is not included (the oracle's is nil). Because other jobs may share the
machine, each figure also gives ``cpu_bound_episodes_per_hour``: workers x 3600 / (mean CPU seconds of an
episode), what the workers achieve when each has a core to itself, and the 1-minute load average.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time


def measure(tasks, workers: int, episodes: int, render: str) -> dict:
    from tgm.evaluate import evaluate

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = evaluate("oracle", "rlbench", tasks, None, episodes=episodes, repeats=1, workers=workers, out_dir=d,
                     render=render, progress=False)
        wall = time.perf_counter() - t0
        recs = [json.loads(x) for x in open(os.path.join(d, "episodes.jsonl"))]
    n = len(recs)
    return {"episodes": n, "wall_s": round(wall, 2), "episodes_per_hour": round(3600 * n / wall),
            "mean_episode_s": round(sum(r["wall_time_s"] for r in recs) / max(1, n), 3),
            "mean_episode_cpu_s": round(sum(r["cpu_time_s"] for r in recs) / max(1, n), 3),
            # what the workers' CPU time allows if each worker had a core to itself (start-up excluded)
            "cpu_bound_episodes_per_hour": round(3600 * workers * n / max(1e-9, sum(r["cpu_time_s"] for r in recs))),
            "mean_actions": round(sum(r["n_actions"] for r in recs) / max(1, n), 2),
            "success_pct": s["overall"]["mean"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", nargs="*", default=["stack_blocks"])
    ap.add_argument("--episodes-per-worker", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="*", default=[1, 2])
    ap.add_argument("--skip-unrendered", action="store_true")
    args = ap.parse_args()
    out = {"benchmark": "eval_throughput", "policy": "oracle", "tasks": args.tasks, "cpus": os.cpu_count(),
           "image_size": 128, "cameras": 4}
    modes = [("rendered", "always")] + ([] if args.skip_unrendered else [("unrendered", "never")])
    for label, render in modes:
        for w in args.workers:
            r = measure(args.tasks, w, max(1, args.episodes_per_worker * w // len(args.tasks)), render)
            out[f"{label}_{w}w"] = r
            out[f"{label}_episodes_per_hour_{w}w"] = r["episodes_per_hour"]
    best2 = out.get("rendered_episodes_per_hour_2w")
    out["target_2w_episodes_per_hour"] = 2000
    out["meets_target_rendered"] = None if best2 is None else best2 >= 2000
    if best2 is not None:
        out["meets_target_cpu_bound"] = out["rendered_2w"]["cpu_bound_episodes_per_hour"] >= 2000
    try:
        out["load_average_1m"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    print(json.dumps(out))


if __name__ == "__main__":
    main()
