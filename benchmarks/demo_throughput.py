"""Demo generation throughput: demos per hour with 1 and 2 workers at 128 px, and bytes per demo.

    python benchmarks/demo_throughput.py [--tasks stack_blocks ...] [--episodes 16]

Prints one JSON line. Target: at least 3,000 demos per hour with 2 workers on a 2-core machine. Worker start-up
(process spawn and imports) is included, as a user would see it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path


def main() -> None:
    from tgm.data.demos import generate_demos

    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", nargs="*", default=["stack_blocks"])
    ap.add_argument("--episodes", type=int, default=16, help="per task and per worker setting")
    ap.add_argument("--image-size", type=int, default=128)
    args = ap.parse_args()
    out = {"image_size": args.image_size, "tasks": args.tasks, "episodes_per_task": args.episodes}
    for workers in (1, 2):
        tmp = Path(tempfile.mkdtemp(prefix="tgm_demo_bench_"))
        try:
            t0 = time.perf_counter()
            m = generate_demos(args.tasks, args.episodes, tmp, seed=0, workers=workers,
                               image_size=args.image_size, progress=False)
            wall = time.perf_counter() - t0
            n = sum(m["episodes"].values())
            out[f"demos_per_hour_{workers}w"] = round(n / wall * 3600, 1)
            out[f"wall_s_{workers}w"] = round(wall, 2)
            out["bytes_per_demo"] = int(m["bytes"] / max(n, 1))
            out["failed_discarded"] = m["failed_discarded"]
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    out["target_demos_per_hour_2w"] = 3000
    print(json.dumps(out))


if __name__ == "__main__":
    main()
