"""The evaluation's worker start-up, spawn against forkserver, side by side: each round runs ``evaluate()`` once per
start method, each in a fresh process as a flow's evaluate stage does (``run_isolated``), and times the call; the
episodes' own seconds (their records' ``wall_time_s`` over the workers) are subtracted, leaving what starting and
stopping the workers cost. Prints one JSON line.

    python benchmarks/eval_start_method.py --policy RUN_OR_POLICY_DIR [--tasks open_drawer] [--episodes 2]
                                           [--workers 2] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

_CHILD = """
import json, os, sys, time
from tgm.evaluate import evaluate
from tgm.evaluate.records import RecordLog
if __name__ == "__main__":
    policy, tasks, episodes, workers, method, out = sys.argv[1:]
    t0 = time.perf_counter()
    evaluate(policy, "rlbench", tasks.split(","), None, episodes=int(episodes), repeats=1, workers=int(workers),
             out_dir=out, progress=False, start_method=method)
    wall = time.perf_counter() - t0
    recs = RecordLog(os.path.join(out, "episodes.jsonl")).load(repair=False)
    print(json.dumps({"wall_s": wall, "episodes_s": sum(r["wall_time_s"] for r in recs), "episodes": len(recs),
                      "success": sorted(f"{r['task']}:{r['seed']}:{r['success']}" for r in recs)}))
"""


def one(policy: str, tasks: str, episodes: int, workers: int, method: str) -> dict:
    with tempfile.TemporaryDirectory() as d:
        script = os.path.join(d, "child.py")
        with open(script, "w") as f:
            f.write(_CHILD)
        out = subprocess.run([sys.executable, script, policy, tasks, str(episodes), str(workers), method,
                              os.path.join(d, "eval")], capture_output=True, text=True, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["overhead_s"] = r["wall_s"] - r["episodes_s"] / workers
    return r


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="oracle")
    ap.add_argument("--tasks", default="open_drawer")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    runs: dict[str, list[dict]] = {"spawn": [], "forkserver": []}
    for _ in range(args.rounds):
        for method in runs:
            runs[method].append(one(args.policy, args.tasks, args.episodes, args.workers, method))
    out = {"benchmark": "eval_start_method", "policy": args.policy, "tasks": args.tasks, "episodes": args.episodes,
           "workers": args.workers, "rounds": args.rounds, "cpus": os.cpu_count(),
           "same_outcomes": len({json.dumps(r["success"]) for rs in runs.values() for r in rs}) == 1}
    for method, rs in runs.items():
        out[method] = {"wall_s": [round(r["wall_s"], 2) for r in rs],
                       "overhead_s": [round(r["overhead_s"], 2) for r in rs],
                       "overhead_s_median": round(statistics.median(r["overhead_s"] for r in rs), 2),
                       "wall_s_median": round(statistics.median(r["wall_s"] for r in rs), 2)}
    out["wall_ratio_forkserver_to_spawn"] = round(out["forkserver"]["wall_s_median"] / out["spawn"]["wall_s_median"], 3)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
