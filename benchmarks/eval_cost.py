"""Where an evaluation's time goes, from its episode records: per arm and task, the episodes, the keyframe actions
an episode ran, the seconds an episode and an action took (the records' own ``wall_time_s``, which include the
expert's replay where a record carries one) and the failure causes. Prints one JSON line.

    python benchmarks/eval_cost.py NAME=DIR [NAME=DIR ...]

``DIR``: a folder holding ``tgm eval`` folders (``.tgm/work/evaluate`` of a main job) or one of them; every
``episodes.jsonl`` below it is read. Two arms of the same job at two commits (``main_job_side_by_side.sh`` keeps
each clone's ``.tgm``) tell longer episodes apart from dearer actions.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from tgm.evaluate.records import RecordLog


def cost(records: list[dict]) -> dict:
    """Figures of one group of episode records."""
    n = len(records)
    actions = sum(int(r.get("n_actions") or 0) for r in records)
    wall = sum(float(r.get("wall_time_s") or 0.0) for r in records)
    return {"episodes": n, "success": sum(bool(r.get("success")) for r in records),
            "actions_per_episode": round(actions / n, 2) if n else None,
            "episode_s": round(wall / n, 3) if n else None,
            "action_s": round(wall / actions, 4) if actions else None, "episode_s_total": round(wall, 1),
            "causes": dict(Counter(r["failure_cause"] for r in records if not r.get("success")))}


def read_records(folder: Path) -> list[dict]:
    files = sorted(folder.rglob("episodes.jsonl"))
    if not files:
        raise SystemExit(f"no episodes.jsonl under {folder}")
    return [r for f in files for r in RecordLog(f).load(repair=False)]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("arms", nargs="+", metavar="NAME=DIR")
    args = ap.parse_args(argv)
    out = {"benchmark": "eval_cost", "arms": {}}
    for arm in args.arms:
        name, sep, folder = arm.partition("=")
        if not sep or not name or not folder:
            ap.error(f"expected NAME=DIR, got {arm!r}")
        recs = read_records(Path(folder))
        tasks = sorted({r["task"] for r in recs})
        out["arms"][name] = {"all": cost(recs), **{t: cost([r for r in recs if r["task"] == t]) for t in tasks}}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
