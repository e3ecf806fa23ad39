"""Expert success sweep: fraction of seeds on which each task's scripted expert succeeds (no rendering).

    python benchmarks/expert_sweep.py --tasks stack_blocks --seeds 50 [--perturbations mo_size distractor]

Prints one JSON line: per (task, setting) success rate, failures by cause, seconds per episode.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter


def main() -> None:
    from tgm.sim.env import TgmEnv
    from tgm.sim.expert import check_expert
    from tgm.sim.tasks import TASK_NAMES

    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", nargs="*", default=None)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--perturbations", nargs="*", default=[])
    args = ap.parse_args()
    tasks = args.tasks or list(TASK_NAMES)
    out = {}
    for task in tasks:
        for setting in [None, *args.perturbations]:
            env = TgmEnv(task, perturbation=setting)
            t0 = time.perf_counter()
            causes, ok = Counter(), 0
            failed_seeds = []
            for s in range(args.first_seed, args.first_seed + args.seeds):
                success, cause = check_expert(env, s)
                ok += success
                if not success:
                    causes[cause] += 1
                    failed_seeds.append(s)
            env.close()
            out[f"{task}/{setting or 'none'}"] = {
                "success_rate": ok / args.seeds, "failures": dict(causes), "failed_seeds": failed_seeds[:20],
                "seconds_per_episode": round((time.perf_counter() - t0) / args.seeds, 3)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
