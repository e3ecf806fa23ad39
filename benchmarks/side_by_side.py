"""Before / after: evaluation episodes/s of a trained policy and training samples/s, measured for several code
checkouts side by side in one run (interleaved rounds, so a change of the machine's speed hits each alike).

    python benchmarks/side_by_side.py --checkouts OLD_DIR NEW_DIR --policy POLICY_DIR
                                      [--tasks stack_cups open_drawer] [--episodes 6] [--steps 20] [--rounds 2]

Each (round, checkout) runs in its own process with that checkout first on ``sys.path`` (this file's code, the
checkout's ``tgm``): one evaluation of ``--policy`` on the validation seeds (RLBench-style suite, one worker process,
the checkout's defaults; episodes/s over the episodes' own wall time, the worker's start-up apart), then
``--steps`` training steps of the quick preset's full model on synthetic clouds (``train_throughput.py``'s step).
The episodes' outcomes are compared across checkouts: a speed-up that changes a result is reported as such.
Prints ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def measure(policy: str, tasks: list[str], episodes: int, steps: int) -> dict:
    import torch

    torch.set_num_threads(1)
    import tgm
    from tgm.evaluate.suites import evaluate

    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        evaluate(policy, "rlbench", tasks, None, episodes=episodes, repeats=1, workers=1, out_dir=d,
                 progress=False, split="val")
        wall = time.perf_counter() - t0
        recs = [json.loads(x) for x in open(os.path.join(d, "episodes.jsonl"))]
    cpu, ep_wall = sum(r["cpu_time_s"] for r in recs), sum(r["wall_time_s"] for r in recs)
    out = {"tgm": str(Path(tgm.__file__).parent.parent), "episodes": len(recs), "eval_wall_s": round(wall, 2),
           "episodes_per_s": round(len(recs) / ep_wall, 4),     # the episodes alone (worker start-up apart)
           "episode_cpu_s": round(cpu / max(1, len(recs)), 3),
           "actions": sum(r["n_actions"] for r in recs),
           "outcomes": [[r["task"], r["seed"], int(r["success"]), r["n_actions"]] for r in sorted(
               recs, key=lambda r: (r["task"], r["seed"]))]}
    sys.path.insert(0, str(HERE.parent))
    import train_throughput

    class Q(list):
        put = list.append

    q = Q()
    train_throughput._measure("quick", "full", "cpu", steps, 3, None, 1, q)
    out.update(samples_per_s=q[0]["samples_per_s"], step_s=q[0]["step_s"], step_cpu_s=q[0]["step_cpu_s"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkouts", nargs="+", required=True, help="code checkouts (folders with tgm/)")
    ap.add_argument("--policy", required=True, help="a policy folder every checkout can load")
    ap.add_argument("--tasks", nargs="+", default=["stack_cups", "open_drawer"])
    ap.add_argument("--episodes", type=int, default=6, help="per task")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--measure", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.measure:
        print(json.dumps(measure(a.policy, a.tasks, a.episodes, a.steps)))
        return
    for co in a.checkouts:
        if not (Path(co) / "tgm" / "__init__.py").exists():
            raise SystemExit(f"{co}: not a checkout (no tgm/__init__.py)")
    results = []
    for r in range(a.rounds):
        for co in a.checkouts:
            co = str(Path(co).resolve())
            env = {**os.environ, "PYTHONPATH": co, "OMP_NUM_THREADS": "1"}
            cmd = [sys.executable, str(HERE), "--checkouts", co, "--policy", a.policy, "--tasks", *a.tasks,
                   "--episodes", str(a.episodes), "--steps", str(a.steps), "--measure", "1"]
            p = subprocess.run(cmd, env=env, cwd=co, capture_output=True, text=True)
            if p.returncode != 0:
                raise SystemExit(f"{co}: measurement failed:\n{p.stderr[-3000:]}")
            results.append({"round": r, "checkout": co, "load_avg_1m": round(os.getloadavg()[0], 2),
                            **json.loads(p.stdout.strip().splitlines()[-1])})
    summary = []
    for co in dict.fromkeys(str(Path(c).resolve()) for c in a.checkouts):
        rs = [x for x in results if x["checkout"] == co]
        summary.append({"checkout": co, "rounds": len(rs),
                        **{k: round(statistics.median(x[k] for x in rs), 4)
                           for k in ("episodes_per_s", "episode_cpu_s", "samples_per_s", "step_cpu_s")}})
    base = summary[0]
    for s in summary[1:]:
        s["episodes_per_s_ratio"] = round(s["episodes_per_s"] / base["episodes_per_s"], 3)
        s["samples_per_s_ratio"] = round(s["samples_per_s"] / base["samples_per_s"], 3)
    first = {x["checkout"]: x["outcomes"] for x in results if x["round"] == 0}
    same = len({json.dumps(o) for o in first.values()}) == 1
    print(json.dumps({"benchmark": "side_by_side", "policy": a.policy, "tasks": a.tasks, "episodes_per_task":
                      a.episodes, "steps": a.steps, "same_outcomes": same, "summary": summary,
                      "results": [{k: v for k, v in x.items() if k != "outcomes"} for x in results]}))


if __name__ == "__main__":
    main()
