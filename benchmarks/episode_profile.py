"""Where a policy episode's time goes: cProfile over closed-loop episodes of a trained policy in this process (one
torch thread), the shares of physics steps, PyBullet's IK, rendering, the network and the expert's replay for the
per-action records (uncached: a fresh derived-file cache; it holds physics and IK of its own, so the shares
overlap). Prints one JSON line.

    python benchmarks/episode_profile.py --policy RUN_OR_POLICY_DIR [--tasks stack_cups,meat_off_grill,open_drawer]
                                         [--episodes 4]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import tempfile

# (share, the profiled function: file suffix, function name)
PARTS = {"physics": ("~", "<built-in method pybullet.stepSimulation>"),
         "ik": ("~", "<built-in method pybullet.calculateInverseKinematics>"),
         "render": ("~", "<built-in method pybullet.getCameraImage>"),
         "network": ("tgm/model/policy.py", "predict_many"),
         "expert_replay": ("tgm/evaluate/actions.py", "expert_plan")}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True)
    ap.add_argument("--tasks", default="stack_cups,meat_off_grill,open_drawer")
    ap.add_argument("--episodes", type=int, default=4)
    args = ap.parse_args(argv)
    os.environ["TGM_CACHE"] = tempfile.mkdtemp(prefix="tgm_profile_")
    import torch

    torch.set_num_threads(1)
    from tgm.evaluate.policies import load_policy
    from tgm.evaluate.rollout import run_episode
    from tgm.sim.env import TgmEnv
    from tgm.sim.seeds import val_seed

    policy, prof, recs = load_policy(args.policy), cProfile.Profile(), []
    for task in args.tasks.split(","):
        env = TgmEnv(task, image_size=128, max_actions=25)
        for e in range(args.episodes):
            prof.enable()
            recs.append(run_episode(env, policy, val_seed(0, e), render=True))
            prof.disable()
        env.close()
    stats = pstats.Stats(prof).stats    # (file, line, name) -> (calls, prim calls, tottime, cumtime, callers)
    total = sum(r["wall_time_s"] for r in recs)
    out = {"benchmark": "episode_profile", "policy": args.policy, "tasks": args.tasks, "episodes": len(recs),
           "actions": sum(r["n_actions"] for r in recs), "episode_s_total": round(total, 2)}
    for part, (suffix, name) in PARTS.items():
        cum = sum(v[3] for (f, _, n), v in stats.items() if n == name and (suffix == "~" or f.endswith(suffix)))
        out[f"{part}_share"] = round(cum / total, 3)
    out["action_s"] = round(total / max(1, out["actions"]), 4)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
