"""When a study's wrong-object failures happen: per variant, on one task, the action at which the episode first
held an object other than the ones the expert moves, the first object it held there, and how many actions the
episode ran against the expert's plan; and where the episode first let go of what it held, against the expert's
keyframe of that action (a release farther than ``--far-m`` is set down at another place than the expert's:
for stack_cups, not on the base cup). MLflow's episode records alone. Prints one JSON line.

    python benchmarks/wrong_object.py --experiment tgm-study --task stack_cups [--far-m 0.13] [--groups 20]
                                      [--tracking-uri URI]
    python benchmarks/wrong_object.py --records NAME=episodes.jsonl[,episodes.jsonl...] ... --task stack_cups

(``--records``: the episode records of ``tgm eval`` folders instead of a study's MLflow runs, one name per arm.)

``--groups N`` also counts the releases by ``variation // N`` (stack_cups: 0 random, 1 black, 2 dark other cups).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install
from tgm_reports.failures import load_records


def wrong_grasps(records: list[dict], task: str) -> dict:
    """Figures of ``task``'s wrong-object episodes in ``records``."""
    wrong = [r for r in records if r["task"] == task and r.get("failure_cause") == "wrong_object"]
    at, objects, first_ok = Counter(), Counter(), 0
    for r in wrong:
        bad = set(r["events"].get("wrong_object") or ())
        holds = [(a["index"], a["held"][0]) for a in r.get("actions", []) if a.get("held")]
        first = next(((i, h) for i, h in holds if h in bad), None)
        at[None if first is None else first[0]] += 1
        objects[first[1] if first else "none"] += 1
        first_ok += bool(holds) and holds[0][1] not in bad
    n = len(wrong)
    return {"episodes": sum(r["task"] == task for r in records), "wrong_object": n,
            "first_wrong_grasp_at": {("none held" if k is None else str(k)): v
                                     for k, v in sorted(at.items(), key=lambda kv: (kv[0] is None, kv[0] or 0))},
            "wrong_object_held": dict(objects.most_common()),
            "first_grasp_was_right": first_ok,
            "actions_median": statistics.median(r["n_actions"] for r in wrong) if wrong else None,
            "expert_plan_length_median": statistics.median(r["expert_plan_length"] for r in wrong
                                                           if r.get("expert_plan_length")) if wrong else None}


def first_release(records: list[dict], task: str, far_m: float, groups: int | None = None) -> dict:
    """Per outcome (success or failure cause): episodes of ``task`` whose first release (an opening action after
    one that held an object) has the expert's keyframe of the same index, also a release, and how many of those
    lie farther than ``far_m`` from it; the median distance; the same by variation group."""
    by_outcome, by_group, dists = Counter(), Counter(), []
    far_outcome, far_group = Counter(), Counter()
    for r in records:
        if r["task"] != task:
            continue
        acts = r.get("actions", [])
        i = next((k for k in range(1, len(acts)) if acts[k - 1].get("held") and acts[k].get("gripper_open")), None)
        expert = acts[i].get("expert") if i is not None else None
        if not expert or not expert.get("gripper_open"):
            continue
        d = float(expert["position_error_m"])
        far = d > far_m
        outcome = r.get("failure_cause") or "success"
        dists.append(d)
        by_outcome[outcome] += 1
        far_outcome[outcome] += far
        if groups:
            g = str(int(r["variation"]) // groups)
            by_group[g] += 1
            far_group[g] += far
    out = {"far_m": far_m, "releases": len(dists), "far": sum(far_outcome.values()),
           "median_m": round(statistics.median(dists), 4) if dists else None,
           "by_outcome": {k: {"releases": n, "far": far_outcome[k]} for k, n in sorted(by_outcome.items())}}
    if groups:
        out["by_variation_group"] = {k: {"releases": n, "far": far_group[k]} for k, n in sorted(by_group.items())}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiment", default="tgm-study")
    ap.add_argument("--task", default="stack_cups")
    ap.add_argument("--far-m", type=float, default=0.13, help="a release farther than this from the expert's")
    ap.add_argument("--groups", type=int, default=None, help="also count releases by variation // GROUPS")
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--records", action="append", default=None, metavar="NAME=FILE[,FILE]",
                    help="episodes.jsonl files of tgm eval (repeatable, one name per arm) instead of MLflow")
    a = ap.parse_args(argv)
    if a.records:
        by_variant = {}
        for item in a.records:
            name, sep, files = item.partition("=")
            if not sep or not files:
                ap.error(f"--records {item!r} must look like NAME=FILE[,FILE]")
            by_variant[name] = [json.loads(line) for f in files.split(",")
                                for line in Path(f).read_text().splitlines() if line.strip()]
    else:
        by_variant = load_records(a.experiment, a.tracking_uri)
    print(json.dumps({"benchmark": "wrong_object", "experiment": None if a.records else a.experiment, "task": a.task,
                      "variants": {v: {**wrong_grasps(recs, a.task),
                                       "first_release": first_release(recs, a.task, a.far_m, a.groups)}
                                   for v, recs in sorted(by_variant.items())}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
