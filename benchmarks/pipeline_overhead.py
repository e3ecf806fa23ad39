"""Pipeline overhead: wall time of an ablation, of a fully cached rerun, and the share of wall time spent in
orchestration and tracking rather than in stages.

    python benchmarks/pipeline_overhead.py [--preset quick] [--work-dir DIR]

Runs ``tgm ablate`` twice in a fresh TGM_HOME (or the given one). Prints one JSON line. Targets: a fully cached
rerun in at most 60 s; orchestration and tracking at most 5% of the first run's wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run(home: Path, args: list[str]) -> tuple[dict, float]:
    env = {**os.environ, "TGM_HOME": str(home)}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "tgm.cli", "ablate", *args], cwd=ROOT, env=env, capture_output=True,
                       text=True)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        sys.stderr.write(p.stderr[-4000:])
        raise SystemExit(p.returncode)
    return json.loads(p.stdout[p.stdout.index("{"):]), wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--home", default=None, help="TGM_HOME to use (default: a fresh temporary one)")
    ap.add_argument("args", nargs="*", help="extra arguments for tgm ablate")
    a = ap.parse_args()
    home = Path(a.home or tempfile.mkdtemp(prefix="tgm_overhead_"))
    args = ["--preset", a.preset, *a.args]
    first, wall1 = run(home, args)
    second, wall2 = run(home, args)
    print(json.dumps({
        "preset": a.preset, "home": str(home),
        "ablation_wall_s": round(wall1, 1), "ablation_flow_s": round(first["wall_time_s"], 1),
        "stage_time_s": round(first["stage_time_s"], 1),
        "orchestration_share": round(first["orchestration_share"], 4),
        "cached_rerun_wall_s": round(wall2, 1), "cached_rerun_flow_s": round(second["wall_time_s"], 1),
        "cached_stages": sum(v == "cached" for v in second["stages"].values()), "stages": len(second["stages"]),
        "success": first["success"], "targets": {"cached_rerun_wall_s": 60, "orchestration_share": 0.05},
    }))


if __name__ == "__main__":
    main()
