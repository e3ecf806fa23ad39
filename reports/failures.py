"""The failure analysis: per variant and task, why episodes failed and at which action, from the episode records
(``episodes.json`` of each evaluate run in MLflow, or a ``tgm eval`` folder's ``episodes.jsonl``).

Columns: episodes and successes; the failure causes (``tgm.evaluate.rollout.FAILURE_CAUSES``); the median action
index of failure; for IK failures, how many targets a robust IK reaches (64 random starts) and how many with the
gripper's symmetric yaw; the episodes with a target outside the episode's object region (``region_dist_m`` > 0);
and the first action's translation and rotation error against the expert's first keyframe (the one action whose
state is the expert's). Records without per-action data count in the causes only.

    python -m tgm_reports.failures --records EVAL_DIR/episodes.jsonl [--variant NAME] [--out failures.md]
    python -m tgm_reports.failures --records BEFORE/episodes.jsonl --records AFTER/episodes.jsonl --paired

``--paired``: the second set against the first on their shared (task, seed) episodes, per task and pooled:
successes, the exact McNemar test (n10 = only the first succeeds, n01 = only the second), IK failures and
episodes with a target outside the object region.
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

import numpy as np

from tgm_reports.tables import Column, Table, to_markdown

CAUSES = ("ik_failure", "wrong_object", "dropped", "collision", "timeout", "sim_crash", "sim_hang")


def _median(xs) -> float | None:
    return round(float(np.median(xs)), 2) if len(xs) else None


def summarise(records: list[dict]) -> dict:
    """One task's (or any group's) failure statistics, as plain numbers."""
    fails = [r for r in records if not r.get("success")]
    out = {"episodes": len(records), "success": len(records) - len(fails)}
    out.update({c: sum(r.get("failure_cause") == c for r in fails) for c in CAUSES})
    out["failed_at_median"] = _median([r["failed_at"] for r in fails if r.get("failed_at") is not None])
    probes = [a["reachability"] for r in fails for a in r.get("actions", []) if a.get("reachability")]
    out["ik_robust_reachable"] = sum(bool(p.get("restarts")) for p in probes)
    out["ik_symmetric_reachable"] = sum(bool(p.get("restarts_symmetric_yaw")) for p in probes)
    out["outside_region"] = sum(any((a.get("region_dist_m") or 0) > 0 for a in r.get("actions", []))
                                for r in records)
    out["outside_by_failure"] = sum(any((a.get("region_dist_m") or 0) > 0 and (r.get("failed_at") is None
                                                                              or a["index"] <= r["failed_at"])
                                        for a in r.get("actions", [])) for r in records)
    first = [r["actions"][0]["expert"] for r in records if r.get("actions") and "expert" in r["actions"][0]]
    out["first_action_cm_median"] = _median([100 * e["position_error_m"] for e in first])
    out["first_action_deg_median"] = _median([e["rotation_error_deg"] for e in first])
    return out


COLUMNS = [("episodes", None), ("success", "max"), *[(c, "min") for c in CAUSES[:5]],
           ("failed_at_median", None), ("ik_robust_reachable", None), ("ik_symmetric_reachable", None),
           ("outside_region", "min"), ("outside_by_failure", "min"), ("first_action_cm_median", "min"), ("first_action_deg_median", "min")]


def failure_table(by_variant: dict[str, list[dict]]) -> Table:
    """The failure-analysis table: one block per variant, one row per task (records of every setting pooled)."""
    from tgm_reports.tables import Block

    blocks = []
    for variant in sorted(by_variant):
        recs = by_variant[variant]
        rows = []
        for task in sorted({r["task"] for r in recs}):
            s = summarise([r for r in recs if r["task"] == task])
            rows.append((task, [s[k] for k, _ in COLUMNS]))
        blocks.append(Block(variant, rows))
    return Table("failures", "Failure analysis", "Why episodes failed, per variant and task (episode records).",
                 "task", [Column(k, best=b) for k, b in COLUMNS], blocks,
                 notes=["ik_robust_reachable / ik_symmetric_reachable: IK failures whose target IK reaches from "
                        "64 random starts / with the gripper turned 180 degrees about its axis.",
                        "outside_region: episodes with a target outside the task's object region "
                        "(Task.object_region: stack_cups where a cup can stand, plus a cup radius, from the "
                        "action space's floor to 0.45 m; other tasks the box 5 cm around the scene's objects "
                        "at the start and the expert's keyframes); outside_by_failure: those with such a target at or "
                        "before the action the episode failed at; first_action_*: the first action against the expert's first keyframe."])


def paired_summary(before: list[dict], after: list[dict]) -> dict:
    """``after`` against ``before`` on their shared (task, seed) episodes: per task and ``all``."""
    from tgm.evaluate.stats import mcnemar_exact

    a = {(r["task"], r["seed"]): r for r in before}
    b = {(r["task"], r["seed"]): r for r in after}
    keys = sorted(set(a) & set(b))
    out = {}
    for task in sorted({k[0] for k in keys}) + ["all"]:
        ks = [k for k in keys if task in ("all", k[0])]
        x = [int(bool(a[k]["success"])) for k in ks]
        y = [int(bool(b[k]["success"])) for k in ks]
        t = mcnemar_exact(x, y)
        sa, sb = summarise([a[k] for k in ks]), summarise([b[k] for k in ks])
        out[task] = {"n": len(ks), "before": sum(x), "after": sum(y), "n10": int(t["n10"]), "n01": int(t["n01"]),
                     "pvalue": round(float(t["pvalue"]), 4),
                     "ik_failure": [sa["ik_failure"], sb["ik_failure"]],
                     "outside_region": [sa["outside_region"], sb["outside_region"]],
                     "outside_by_failure": [sa["outside_by_failure"], sb["outside_by_failure"]],
                     "causes_after": {c: sb[c] for c in CAUSES if sb[c]}}
    return out


def load_records(experiment: str, tracking_uri: str | None = None, parent_run_id: str | None = None,
                 suite: str | None = None, split: str | None = None) -> dict[str, list[dict]]:
    """The episode records of every evaluate run below the study run (of ``suite`` and ``split`` where given), by
    variant (MLflow alone)."""
    import tempfile

    from tgm.track import contract as c
    from tgm.track.mlflow_store import Tracker

    tracker = Tracker(tracking_uri, experiment, create=False)
    parent = tracker.client.get_run(parent_run_id) if parent_run_id else tracker.latest_parent()
    if parent is None:
        return {}
    out: dict[str, list[dict]] = {}
    frontier = [parent.info.run_id]
    while frontier:
        kids = [r for pid in frontier for r in tracker.find_runs(parent_id=pid)]
        frontier = [r.info.run_id for r in kids]
        for r in kids:
            tags = r.data.tags
            if tags.get("stage") != "evaluate" or r.info.status != "FINISHED" or \
                    (suite and tags.get("suite") != suite) or (split and tags.get("split", c.TEST_SPLIT) != split):
                continue
            with tempfile.TemporaryDirectory() as d:
                try:
                    recs = json.loads(Path(tracker.client.download_artifacts(
                        r.info.run_id, c.EPISODES_ARTIFACT, d)).read_text())
                except Exception:  # noqa: BLE001 - older runs without the records
                    continue
            out.setdefault(r.data.tags.get("variant", "?"), []).extend(recs)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--records", type=Path, action="append", required=True,
                    help="episodes.jsonl, or gzipped (.gz; repeatable)")
    ap.add_argument("--variant", action="append", help="a name per --records (default: the folder names)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--json", action="store_true", help="print the per-task numbers as JSON")
    ap.add_argument("--paired", action="store_true", help="the second --records against the first")
    ap.add_argument("--refresh-regions", action="store_true", help="recompute the object regions from the tasks")
    a = ap.parse_args(argv)
    names = a.variant or [p.parent.name for p in a.records]
    read = lambda p: gzip.decompress(p.read_bytes()).decode() if p.suffix == ".gz" else p.read_text()  # noqa: E731
    by_variant = {n: [json.loads(line) for line in read(p).splitlines() if line.strip()]
                  for n, p in zip(names, a.records)}
    if a.refresh_regions:
        from tgm.evaluate.actions import refresh_regions

        by_variant = {n: refresh_regions(rs) for n, rs in by_variant.items()}
    if a.paired:
        first, second = list(by_variant.values())[:2]
        print(json.dumps(paired_summary(first, second), indent=1))
        return
    if a.json:
        print(json.dumps({v: {t: summarise([r for r in rs if r["task"] == t]) for t in sorted({r["task"] for r in rs})}
                          for v, rs in by_variant.items()}, indent=1))
        return
    text = to_markdown(failure_table(by_variant))
    if a.out:
        import shlex
        import sys

        args = list(sys.argv[1:] if argv is None else argv)
        head = f"Generated by `python -m tgm_reports.failures {shlex.join(args)}`.\n\n"
        a.out.write_text(head + text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
