"""The renderer's shade on the object an instruction names by colour (the colour swap's ``BLACK_SHADE``): per
pixel of stack_cups' base cup, rgb = albedo x shade; prints one JSON line with the shade's quantiles over the
non-black base cups of ``--seeds`` scenes and the largest deviation from that model.

    python benchmarks/named_shade.py [--seeds 12] [--image-size 128]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install
from tgm.core.types import MASK_NAMED
from tgm.sim.env import TgmEnv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--image-size", type=int, default=128)
    args = ap.parse_args()
    env = TgmEnv("stack_cups", image_size=args.image_size)
    shades, worst, scenes = [], 0.0, 0
    for seed in range(args.seeds):
        env.reset(seed=seed)
        obs = env.world.observe(semantic=True)
        albedo = np.asarray(env.task.base.color[:3], np.float64)
        if albedo @ albedo < 0.05:
            continue
        px = obs["rgb"][(obs["semantic"] & MASK_NAMED) > 0].astype(np.float64) / 255.0
        s = px @ albedo / (albedo @ albedo)
        worst = max(worst, float(np.abs(px - s[:, None] * albedo).max()))
        shades.append(s)
        scenes += 1
    env.close()
    s = np.concatenate(shades)
    print(json.dumps({"benchmark": "named_shade", "scenes": scenes, "pixels": int(s.size),
                      "shade_p10": round(float(np.percentile(s, 10)), 3), "shade_median": round(float(np.median(s)), 3),
                      "shade_p90": round(float(np.percentile(s, 90)), 3), "max_abs_residual": round(worst, 4),
                      "image_size": args.image_size}))


if __name__ == "__main__":
    main()
