"""How densely the rendered views are filled at each point budget (``replay.max_points``), on validation keyframes.

    python benchmarks/view_density.py [--tasks open_drawer,stack_cups] [--episodes 6] [--points 8192,16384,32768,0]

For every keyframe of the expert on validation seeds (``tgm.evaluate.keyframes.validation_keyframes``, the cloud
subsampled as the replay and the policy do; 0 = every point of the four cameras) per task and keyframe index: the
points kept, those inside stage 2's 0.2 m cube around the keyframe's target, and the occupied fraction of each view
of stage 2 (24 px, quick's) and of stage 1's top view (48 px). Prints ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="open_drawer,stack_cups")
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--points", default="8192,16384,32768,0")
    args = ap.parse_args(argv)
    import torch

    from tgm.evaluate.keyframes import validation_keyframes
    from tgm.model.render import VIEWS, render_views, zoom_bounds

    torch.set_num_threads(1)
    out = {"benchmark": "view_density", "episodes": args.episodes, "points": {}}
    for mp in (int(p) for p in args.points.split(",")):
        rows = defaultdict(list)
        for s in validation_keyframes(args.tasks.split(","), args.episodes, {"image_size": 128}, mp or 1 << 40):
            p, a = torch.as_tensor(s["points"], dtype=torch.float32), torch.as_tensor(s["action"][:3], dtype=torch.float32)
            rgb = torch.as_tensor(s["rgb"])
            occ2 = render_views(p, rgb, zoom_bounds(a, 0.2), 24).occupancy[0, :, 0].mean((1, 2)).tolist()
            top1 = render_views(p, rgb, size=48).occupancy[0, 0, 0].mean().item()
            rows[f"{s['task']}/{s['step']}"].append([len(p), int(((p - a).abs().amax(1) < 0.1).sum()), *occ2, top1])
        out["points"][str(mp or "all")] = {
            k: dict(zip(["points", "in_stage2_cube", *(f"stage2_{v}_occupied" for v in VIEWS), "stage1_top_occupied"],
                        np.round(np.mean(r, axis=0), 3).tolist())) for k, r in sorted(rows.items())}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
