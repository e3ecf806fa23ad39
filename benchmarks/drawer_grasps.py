"""Where a policy's first open_drawer grasp falls in the cabinet's own frame, per drawer: the measurement behind
the bottom drawer's misses (a grasp on the drawer's side edge instead of its centre fin).

For the expert's first keyframe (the fin grasp) on validation seeds ``val_seed(0, 0..N-1)``, the network's
prediction and the target are mapped into the cabinet's base frame (x back, y across the drawer, z up); a miss is
a prediction more than 3 cm from the target, an edge grasp one with |y| > 6 cm (the drawers are 20 cm wide, the fin
sits at y = 0). Each sample also carries stage 1's per-view heatmap peak error (``view_report``). Prints one JSON
line of counts per drawer; ``--out`` writes the samples too.

    python benchmarks/drawer_grasps.py --policy POLICY_DIR [--episodes 30] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install


def main(argv=None) -> None:
    import torch

    from tgm.evaluate.keyframes import predict_samples, validation_keyframes, view_report, with_embeddings
    from tgm.model.policy import load_checkpoint_policy
    from tgm.sim.env import TgmEnv
    from tgm.sim.tasks import _articulated_util as au
    from tgm.sim.tasks.open_drawer import OpenDrawer

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True)
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    pol = load_checkpoint_policy(a.policy)
    samples = [s for s in with_embeddings(validation_keyframes(["open_drawer"], a.episodes, {"image_size": 128},
                                                               pol.max_points), pol.embed) if s["step"] == 0]
    pred = predict_samples(pol.net, samples)
    env = TgmEnv("open_drawer", image_size=16)
    rows = []
    try:
        for s, p in zip(samples, pred):
            env.reset_state_only(int(s["seed"]))
            body = env.task.cabinet.body
            t_local = au.to_local(env.world, body, s["action"][:3])
            p_local = au.to_local(env.world, body, p[:3])
            rows.append({"seed": int(s["seed"]), "drawer": au.DRAWER_NAMES[int(s["variation"])],
                         "target_local": [round(float(v), 4) for v in t_local],
                         "pred_local": [round(float(v), 4) for v in p_local],
                         "error_cm": round(100 * float(np.linalg.norm(p[:3] - s["action"][:3])), 2),
                         "views": view_report(pol.net, s)})
    finally:
        env.close()
    summary = {}
    for d in au.DRAWER_NAMES[:OpenDrawer.n_variations]:
        rs = [r for r in rows if r["drawer"] == d]
        miss = [r for r in rs if r["error_cm"] > 3]
        summary[d] = {"n": len(rs), "miss_over_3cm": len(miss),
                      "edge_grasps": sum(abs(r["pred_local"][1] - r["target_local"][1]) > 0.06 for r in miss),
                      "median_error_cm": round(float(np.median([r["error_cm"] for r in rs])), 2) if rs else None}
    out = {"policy": str(a.policy), "episodes": a.episodes, "drawers": summary}
    print(json.dumps(out))
    if a.out:
        Path(a.out).write_text(json.dumps({**out, "samples": rows}, indent=1))


if __name__ == "__main__":
    main()
