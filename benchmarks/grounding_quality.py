"""How well a policy's learned colour grounding picks the object its instruction names, on validation keyframes.

    python benchmarks/grounding_quality.py --policy P [P ...] [--tasks stack_cups] [--episodes 10]

For every keyframe of the expert on validation seeds (``tgm.evaluate.keyframes.validation_keyframes``, whose label
bits mark the named object) the first colour read by each stage's ``ColorGrounding`` is matched against every
point, and each palette-coloured object of the scene gets the mean match of its points (the points within the
object's footprint, 5 cm of its centre in xy, above the table; only keyframes whose objects stand more than 10 cm
apart, so no footprint holds another object's points). Per policy and stage: how often the named object
has the highest mean match (``choice_acc``, the grounding's cup choice), the per-point precision and recall of
match > 0.5 against the named mask, and the RGB distance of the colour read to the named palette colour; also per
stack_cups mode (the other cups of random, black or dark colours). Prints ONE JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout without install


def _stage_colours(net, sample) -> list:
    """The first colour each stage's grounding reads for ``sample`` ([3] per stage), by a forward hook."""
    import torch

    from tgm.model.batch import collate

    got = []
    hooks = [m.grounding.register_forward_hook(lambda mod, args, out: got.append(args[1][0, 0].clone()))
             for m in (net.stage1, net.stage2) if m is not None and m.grounding is not None]
    try:
        with torch.no_grad():
            net.predict_batch(collate([sample]))
    finally:
        for h in hooks:
            h.remove()
    return got


def _summary(rows: list[dict]) -> dict:
    med = lambda k: round(float(np.median([r[k] for r in rows])), 3)  # noqa: E731
    return {"n": len(rows), "choice_acc": round(float(np.mean([r["choice_ok"] for r in rows])), 3),
            "precision_median": med("precision"), "recall_median": med("recall"), "rgb_error_median": med("rgb_error")}


def measure(policy: str, tasks: list[str], episodes: int) -> dict:
    import torch

    from tgm.core.types import MASK_NAMED
    from tgm.evaluate.keyframes import validation_keyframes, with_embeddings
    from tgm.evaluate.policies import load_policy
    from tgm.sim.colors import COLOR_NAMES, COLORS
    from tgm.sim.tasks.stack_cups import MODES

    torch.set_num_threads(1)
    pol = load_policy(policy)
    net = pol.net.eval()
    if not net.cfg.color_grounding or net.cfg.color_grounding_oracle:
        raise SystemExit(f"{policy}: no learned colour grounding (model.color_grounding = 0 or the oracle)")
    samples = with_embeddings(validation_keyframes(tasks, episodes, None, pol.max_points), pol.embed)
    rows = []
    for s in samples:
        named = [o for o in s.get("objects", []) if o["named"]]
        xy = np.array([o["xy"] for o in s.get("objects", [])]).reshape(-1, 2)
        apart = len(xy) < 2 or np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(len(xy), 1)].min() > 0.1
        if len(named) != 1 or s.get("semantic") is None or not apart:   # a stacked cup hides whose points are whose
            continue
        pts, rgb = np.asarray(s["points"]), torch.as_tensor(np.asarray(s["rgb"]), dtype=torch.float32) / 255.0
        sem = (np.asarray(s["semantic"]) & MASK_NAMED) > 0
        for stage, colour in enumerate(_stage_colours(net, s)):
            grounding = (net.stage1, net.stage2)[stage].grounding
            with torch.no_grad():
                m = grounding.match(rgb, colour[None, None].expand(len(rgb), 1, 3))[:, 0].numpy()
            score = {}
            for o in s["objects"]:
                near = (np.linalg.norm(pts[:, :2] - np.asarray(o["xy"]), axis=1) < 0.05) & (pts[:, 2] > 0.005)
                if near.any() and not o["held"]:
                    score[o["name"]] = float(m[near].mean())
            hit = m > 0.5
            rows.append({"stage": stage + 1, "task": s["task"], "seed": s.get("seed"), "variation": s.get("variation"),
                         "choice_ok": bool(score) and max(score, key=score.get) == named[0]["name"],
                         "precision": float((hit & sem).sum() / max(hit.sum(), 1)),
                         "recall": float((hit & sem).sum() / max(sem.sum(), 1)),
                         "rgb_error": float(np.linalg.norm(colour.numpy() - np.asarray(COLORS[named[0]["color"]]))),
                         "colour": named[0]["color"]})
    out = {"policy": policy, "samples": len(samples), "stages": {}}
    for stage in sorted({r["stage"] for r in rows}):
        sel = [r for r in rows if r["stage"] == stage]
        by_mode = defaultdict(list)
        for r in sel:      # stack_cups' variation: colour + len(COLOR_NAMES) x mode
            mode = MODES[int(r["variation"]) // len(COLOR_NAMES)] if r["task"] == "stack_cups" else "-"
            by_mode[mode].append(r)
        out["stages"][f"stage{stage}"] = {
            "all": _summary(sel), "modes": {k: _summary(v) for k, v in sorted(by_mode.items())},
            "wrong_colours": sorted({r["colour"] for r in sel if not r["choice_ok"]})}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", nargs="+", required=True)
    ap.add_argument("--tasks", default="stack_cups")
    ap.add_argument("--episodes", type=int, default=10)
    a = ap.parse_args()
    print(json.dumps({"benchmark": "grounding_quality", "tasks": a.tasks, "episodes": a.episodes,
                      "results": [measure(p, a.tasks.split(","), a.episodes) for p in a.policy]}))


if __name__ == "__main__":
    main()
