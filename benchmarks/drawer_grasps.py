"""Where a policy's first open_drawer grasp falls in the cabinet's own frame, per drawer: the measurement behind
the bottom drawer's misses (a grasp on the drawer's side edge instead of its centre fin).

For the expert's first keyframe (the fin grasp) on validation seeds ``val_seed(0, 0..N-1)``, the network's
prediction and the target are mapped into the cabinet's base frame (x back, y across the drawer, z up); a miss is a
prediction more than 3 cm from the target, an edge grasp one with |y| > 6 cm (the drawers are 20 cm wide, the fin
sits at y = 0), an other-drawer grasp one more than half a section (``CAB_H`` / 2) above or below the fin. Each
sample also carries stage 1's per-view heatmap peak error (``view_report``) and the error when the robot's points
(its rest-pose boxes, ``tgm.sim.robot.rest_pose_boxes``) are moved in y by the fin's own y (the gripper over the
fin: ``error_gripper_over_cm``), by minus it (``error_gripper_away_cm``), 0.35 m to the side away from the fin (off
the cabinet in every view: ``error_gripper_aside_cm``) or removed (``error_robot_removed_cm``): whether the grasp
follows the gripper's place, and whether as an anchor (the aside move pulls the grasp away) or by covering the
cabinet (it does not). Prints one JSON line of counts per drawer; ``--out`` writes the samples too.

    python benchmarks/drawer_grasps.py --policy DIR[,DIR...] [--episodes 30] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install


def measure(policy: str, episodes: int, samples_cache: dict) -> list[dict]:
    """The per-sample rows of one policy (see the module docstring)."""
    from tgm.evaluate.keyframes import predict_samples, validation_keyframes, view_report, with_embeddings
    from tgm.model.policy import load_checkpoint_policy
    from tgm.sim.env import TgmEnv
    from tgm.sim.robot import rest_pose_mask
    from tgm.sim.tasks import _articulated_util as au

    pol = load_checkpoint_policy(policy)
    if "samples" not in samples_cache:      # the expert's keyframes do not depend on the policy
        samples_cache["samples"] = [s for s in validation_keyframes(["open_drawer"], episodes, {"image_size": 128},
                                                                    pol.max_points) if s["step"] == 0]
    samples = with_embeddings(samples_cache["samples"], pol.embed)

    def predicted(dy) -> np.ndarray:      # the robot's points moved in y by dy(fin's y); None: removed
        moved = []
        for s in samples:
            pts, robot = s["points"].copy(), rest_pose_mask(s["points"])
            if dy is None:
                moved.append({**s, **{k: s[k][~robot] for k in ("points", "rgb", "semantic")
                                      if s.get(k) is not None}})
                continue
            pts[robot, 1] += dy(s["action"][1])
            moved.append({**s, "points": pts})
        return predict_samples(pol.net, moved)

    pred, over, away = predict_samples(pol.net, samples), predicted(lambda y: y), predicted(lambda y: -y)
    # off the cabinet: 0.35 m across, to the side away from the fin (no longer above the cabinet in any view)
    aside, removed = predicted(lambda y: -0.35 * np.sign(y or 1.0)), predicted(None)
    env = TgmEnv("open_drawer", image_size=16)
    rows = []
    try:
        for s, p, po, pa, ps, pr in zip(samples, pred, over, away, aside, removed):
            env.reset_state_only(int(s["seed"]))
            body, t = env.task.cabinet.body, s["action"][:3]
            rows.append({"seed": int(s["seed"]), "drawer": au.DRAWER_NAMES[int(s["variation"])],
                         "target_local": [round(float(v), 4) for v in au.to_local(env.world, body, t)],
                         "pred_local": [round(float(v), 4) for v in au.to_local(env.world, body, p[:3])],
                         **{k: round(100 * float(np.linalg.norm(q[:3] - t)), 2) for k, q in
                            (("error_cm", p), ("error_gripper_over_cm", po), ("error_gripper_away_cm", pa),
                             ("error_gripper_aside_cm", ps), ("error_robot_removed_cm", pr))},
                         "views": view_report(pol.net, s)})
    finally:
        env.close()
    return rows


def summarise(rows: list[dict]) -> dict:
    from tgm.sim.tasks import _articulated_util as au

    out = {}
    for d in au.DRAWER_NAMES:
        rs = [r for r in rows if r["drawer"] == d]
        miss = [r for r in rs if r["error_cm"] > 3]
        out[d] = {"n": len(rs), "miss_over_3cm": len(miss),
                  "edge_grasps": sum(abs(r["pred_local"][1] - r["target_local"][1]) > 0.06 for r in miss),
                  "other_drawer_grasps": sum(abs(r["pred_local"][2] - r["target_local"][2]) > au.CAB_H / 2
                                             for r in miss),
                  "miss_with_gripper_over_fin": sum(r["error_gripper_over_cm"] > 3 for r in rs),
                  "miss_with_gripper_away": sum(r["error_gripper_away_cm"] > 3 for r in rs),
                  "miss_with_gripper_aside": sum(r.get("error_gripper_aside_cm", 0) > 3 for r in rs),
                  "miss_with_robot_removed": sum(r.get("error_robot_removed_cm", 0) > 3 for r in rs),
                  "median_error_cm": round(float(np.median([r["error_cm"] for r in rs])), 2) if rs else None}
    return out


def main(argv=None) -> None:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="one policy folder, or several separated by commas")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--command", default="", help="how the policies were made, kept in the output")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    cache, per = {}, {}
    for policy in a.policy.split(","):
        per[policy] = measure(policy, a.episodes, cache)
    out = {"episodes": a.episodes, "command": a.command,
           "policies": {p: summarise(rows) for p, rows in per.items()},
           "all": summarise([r for rows in per.values() for r in rows])}
    print(json.dumps(out))
    if a.out:
        Path(a.out).write_text(json.dumps({**out, "samples": per}, indent=1) + "\n")


if __name__ == "__main__":
    main()
