"""Open-loop action errors: the network's prediction against the expert's keyframe, on training samples and on
held-out validation keyframes (the expert replayed on validation seeds, observed before each keyframe exactly as
the evaluator observes the scene).

Errors per sample: translation (m), the geodesic rotation angle (deg; circular by construction) and the same
modulo the Panda hand's 180-degree symmetry about its axis, gripper state agreement; ``summary`` gives the
median and 90th percentile. ``view_report`` adds, per stage-1 view, whether the target projects inside it, how
many rendered pixels lie within 2 px of it and where the view's heatmap peak falls (cm from the target in the
view's plane): the measurements behind a mislocalisation.

    python -m tgm.evaluate.keyframes --policy POLICY_DIR --tasks stack_cups,... --episodes 10 [--views] [--out FILE]
    python -m tgm.evaluate.keyframes --summarise FILE       # the per-view summary of a --views run

``--counterfactual`` asks whether the policy reads the colour: each keyframe is predicted again with the colour word
of another object of the scene (``colour_counterfactuals``).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tgm.core.action import Action
from tgm.core.geometry import quat_angle

_FLIP = (0.0, 0.0, 1.0, 0.0)    # 180 degrees about the gripper's own z axis (xyzw)


def _qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def action_errors(pred, target) -> dict[str, np.ndarray]:
    """Per-row errors of predicted against target actions ([N, 8] each)."""
    pred, target = np.asarray(pred, float).reshape(-1, 8), np.asarray(target, float).reshape(-1, 8)
    trans = np.linalg.norm(pred[:, :3] - target[:, :3], axis=1)
    rot, sym = [], []
    for p, t in zip(pred, target):
        qp, qt = Action.from_array(p).quaternion, Action.from_array(t).quaternion
        a = quat_angle(qp, qt)
        rot.append(a)
        sym.append(min(a, quat_angle(_qmul(qp, _FLIP), qt)))
    return {"translation_m": trans, "rotation_deg": np.degrees(rot), "rotation_sym_deg": np.degrees(sym),
            "gripper_ok": (pred[:, 6] > 0.5) == (target[:, 6] > 0.5)}


def summary(errors: dict, prefix: str = "") -> dict[str, float]:
    """Median and 90th percentile of translation (cm) and rotation (deg) errors, gripper accuracy, count."""
    t = 100 * np.asarray(errors["translation_m"], float)
    if not t.size:
        return {}
    out = {f"{prefix}n": int(t.size)}
    for name, v in (("translation_cm", t), ("rotation_deg", errors["rotation_deg"]),
                    ("rotation_sym_deg", errors["rotation_sym_deg"])):
        out[f"{prefix}{name}_median"] = round(float(np.median(v)), 3)
        out[f"{prefix}{name}_p90"] = round(float(np.percentile(v, 90)), 3)
    out[f"{prefix}gripper_acc"] = round(float(np.mean(errors["gripper_ok"])), 4)
    return out


def pooled_summary(paths) -> dict:
    """The summary over every sample of several ``--out`` files: all, and per task."""
    from pathlib import Path

    rows = [r for p in paths for r in json.loads(Path(p).read_text())["samples"]]
    if not rows:
        raise ValueError(f"no samples in {', '.join(map(str, paths))}")

    def errors(sel):
        return {k: np.array([r[k] for r in sel]) for k in ("translation_m", "rotation_deg", "rotation_sym_deg",
                                                            "gripper_ok")}
    tasks = sorted({r["task"] for r in rows})
    return {"files": [str(p) for p in paths], "all": summary(errors(rows)),
            "tasks": {t: summary(errors([r for r in rows if r["task"] == t])) for t in tasks}}


def predict_samples(net, samples: list[dict], batch_size: int = 8) -> np.ndarray:
    """The network's actions for samples (``tgm.model.batch`` samples carrying their ``embedding``)."""
    import torch

    from tgm.model.batch import collate

    was_training = net.training
    net.eval()
    out = []
    try:
        with torch.no_grad():
            for i in range(0, len(samples), batch_size):
                out.append(net.predict_batch(collate(samples[i:i + batch_size])).numpy())
    finally:
        net.train(was_training)
    return np.concatenate(out) if out else np.zeros((0, 8))


def validation_keyframes(tasks, episodes: int, sim_options: dict | None = None, max_points: int = 8192,
                         first: int = 0) -> list[dict]:
    """Samples of the expert's keyframes on validation seeds ``val_seed(0, first .. first + episodes - 1)`` of
    each task: the fused cloud observed before each keyframe (subsampled as ``CheckpointPolicy`` does, with the
    full label bits: the robot's and the named object's), the instruction, the gripper state and the keyframe
    index. Episodes where the expert fails are skipped."""
    from tgm.core.pointcloud import stacked_cloud
    from tgm.model.batch import make_sample
    from tgm.sim.env import TgmEnv
    from tgm.sim.seeds import val_seed

    out = []
    for task in tasks:
        env = TgmEnv(task, **(sim_options or {}))
        env.semantic = True
        try:
            for i in range(first, first + episodes):
                seed = val_seed(0, i)
                obs = env.stack(env.reset(seed=seed)[0])
                episode, success = [], False
                for k, action in enumerate(env.expert_actions()):
                    xyz, rgb, labels = stacked_cloud(obs, max_points, np.random.default_rng([0, seed, k]))
                    episode.append(make_sample(xyz, rgb, env.instruction, action.to_array(), task, seed=seed,
                                               semantic=labels,
                                               gripper_open=float(obs["gripper_open"]), step=k,
                                               variation=int(env.variation), objects=_scene_objects(env.world)))
                    o, _, terminated, truncated, info = env.step(action)
                    obs = env.stack(o)
                    if terminated or truncated:
                        success = bool(info["success"])
                        break
                    if k >= 24:
                        break
                if success:
                    out.extend(episode)
        finally:
            env.close()
    return out


def _scene_objects(world) -> list[dict]:
    """The scene's objects with a palette colour, where they stand and whether the gripper holds them."""
    from tgm.sim.colors import palette_name

    held = set(world.grasped_objects())
    out = []
    for name, o in world.objects.items():
        color = palette_name(o.color)
        if color is not None:
            out.append({"name": name, "color": color, "xy": [round(float(v), 4) for v in world.pose(name)[0][:2]],
                        "named": bool(o.semantic_color), "held": name in held})
    return out


def colour_counterfactuals(pol, samples: list[dict], pred: np.ndarray) -> list[dict]:
    """Does the policy read the instruction? Each sample predicted again (1) with the colour word of every other
    (not held, uniquely coloured) object of the scene, where the instruction names one palette colour: how far the
    predicted position moves and whether it lands on that object (xy within 6 cm); (2) with the first paraphrase
    of every other variation of its task (``object`` None): how far it moves."""
    import re

    from tgm.augment.color_swap import named_color
    from tgm.sim.tasks import get_task

    rows, alt = [], []

    def add(s, i, text, obj):
        alt.append({**s, "instruction": text, "embedding": pol.embed(text)})
        rows.append({"task": s["task"], "seed": s["seed"], "step": s["step"], "sample": i, "instruction": text,
                     "object": None if obj is None else obj["name"], "object_xy": None if obj is None else obj["xy"]})

    for i, s in enumerate(samples):
        old = named_color(s["instruction"])
        objs = s.get("objects") or []
        counts = {}
        for o in objs:
            counts[o["color"]] = counts.get(o["color"], 0) + 1
        for o in objs:
            if old is not None and not (o["named"] or o["held"] or o["color"] == old or counts[o["color"]] > 1):
                add(s, i, re.sub(rf"\b{old}\b", o["color"], s["instruction"]), o)
        task = get_task(s["task"])
        for v in range(task.n_variations):
            if v != s.get("variation") and task.n_variations <= 3:
                add(s, i, task.instructions(v)[0], None)
    if not rows:
        return []
    moved = predict_samples(pol.net, alt)
    for r, p in zip(rows, moved):
        base = pred[r["sample"]]
        r["moved_cm"] = round(100 * float(np.linalg.norm(p[:3] - base[:3])), 2)
        if r["object_xy"] is not None:
            r["to_object_cm"] = round(100 * float(np.linalg.norm(p[:2] - np.asarray(r["object_xy"]))), 2)
            r["before_to_object_cm"] = round(100 * float(np.linalg.norm(base[:2] - np.asarray(r["object_xy"]))), 2)
    return rows


def counterfactual_summary(rows: list[dict]) -> dict:
    """Per task and keyframe step: the colour pairs (the share whose prediction moved more than 5 cm, and that
    lands on the newly named object, within 6 cm, before and after the word changed) and the variation pairs (the
    share that moved more than 5 cm)."""
    out = {}
    for key in sorted({(r["task"], r["step"]) for r in rows}):
        rs = [r for r in rows if (r["task"], r["step"]) == key]
        cell = {}
        for kind, sel in (("colour", [r for r in rs if r["object"] is not None]),
                          ("variation", [r for r in rs if r["object"] is None])):
            if sel:
                cell[kind] = {"pairs": len(sel), "moved_over_5cm": int(sum(r["moved_cm"] > 5 for r in sel)),
                              "moved_cm_median": round(float(np.median([r["moved_cm"] for r in sel])), 2)}
                if kind == "colour":
                    cell[kind]["on_object_before"] = int(sum(r["before_to_object_cm"] <= 6 for r in sel))
                    cell[kind]["on_object_after"] = int(sum(r["to_object_cm"] <= 6 for r in sel))
        out[f"{key[0]}:{key[1]}"] = cell
    return out


def with_embeddings(samples: list[dict], embed) -> list[dict]:
    """Samples with ``embedding`` set by ``embed(instruction)``."""
    return [{**s, "embedding": embed(s["instruction"])} for s in samples]


def view_report(net, sample: dict) -> list[dict]:
    """Per stage-1 view of one sample: target inside, occupied pixels within 2 px of the target, the heatmap
    peak's distance (cm) from the target in the view's plane, and the rendered colour's brightness there."""
    import torch

    from tgm.model.batch import collate
    from tgm.model.render import VIEWS, as_bounds, world_to_pixel

    batch = collate([sample])
    net.eval()
    with torch.no_grad():
        bounds = as_bounds(net.scene_bounds, 1)
        views = net.render(batch, bounds, net.stage1.image_size)
        out = net.stage1(views, batch["text"], batch.get("proprio"))
    size = net.stage1.image_size
    px_m = float((bounds[0, 3] - bounds[0, 0]) / size)
    uv = world_to_pixel(torch.as_tensor(sample["action"][:3])[None], bounds, size)[0]      # [V, 2]
    rows = []
    for v, name in enumerate(VIEWS):
        u, w = float(uv[v, 0]), float(uv[v, 1])
        inside = 0 <= u < size and 0 <= w < size
        occ = views.occupancy[0, v, 0]
        cu, cw = int(np.clip(u, 0, size - 1)), int(np.clip(w, 0, size - 1))
        near = occ[max(0, cw - 2):cw + 3, max(0, cu - 2):cu + 3]
        rgb = views.rgb[0, v, :, max(0, cw - 2):cw + 3, max(0, cu - 2):cu + 3]
        peak = int(out["heatmap_logits"][0, v].flatten().argmax())
        pr, pc = divmod(peak, size)
        rows.append({"view": name, "target_inside": bool(inside), "occupied_near": int(near.sum()),
                     "brightness_near": round(float(rgb.sum() / max(1.0, 3 * float(near.sum()))), 3),
                     "peak_error_cm": round(100 * px_m * float(np.hypot(pc + 0.5 - u, pr + 0.5 - w)), 2)})
    return rows


def views_summary(rows: list[dict]) -> dict:
    """Per task and view, over samples with a view report: the share with the target inside the view, the median
    occupied pixels within 2 px of it, and the median and 90th percentile of the peak's error (cm); and how
    often the translation error exceeds 5 cm while that view's peak is within 5 cm (the other views chose)."""
    out = {}
    for task in sorted({r["task"] for r in rows if r.get("views")}):
        rs = [r for r in rows if r["task"] == task and r.get("views")]
        per = {}
        for v, name in enumerate(("top", "front", "side")):
            pk = np.array([r["views"][v]["peak_error_cm"] for r in rs])
            per[name] = {"inside": round(float(np.mean([r["views"][v]["target_inside"] for r in rs])), 3),
                         "occupied_near_median": float(np.median([r["views"][v]["occupied_near"] for r in rs])),
                         "peak_cm_median": round(float(np.median(pk)), 2),
                         "peak_cm_p90": round(float(np.percentile(pk, 90)), 2),
                         "peak_within_5cm_but_miss": int(sum(r["views"][v]["peak_error_cm"] <= 5
                                                             and r["translation_m"] > 0.05 for r in rs))}
        out[task] = {"n": len(rs), "miss_over_5cm": int(sum(r["translation_m"] > 0.05 for r in rs)), **per}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="open-loop action errors on validation keyframes")
    ap.add_argument("--policy")
    ap.add_argument("--tasks")
    ap.add_argument("--summarise", help="print the views summary of an --out file of an earlier --views run")
    ap.add_argument("--pool", nargs="+", metavar="OUT", help="one summary (all, per task) over the samples of "
                    "several --out files, e.g. one per training seed")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--views", action="store_true", help="add the per-view report of each sample")
    ap.add_argument("--counterfactual", action="store_true",
                    help="also predict each sample with the colour word of another object of the scene")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    if a.summarise:
        from pathlib import Path

        print(json.dumps(views_summary(json.loads(Path(a.summarise).read_text())["samples"]), indent=1))
        return
    if a.pool:
        print(json.dumps(pooled_summary(a.pool), indent=1))
        return
    if not (a.policy and a.tasks):
        ap.error("--policy and --tasks are required")
    import torch

    from tgm.model.policy import load_checkpoint_policy

    torch.set_num_threads(1)
    pol = load_checkpoint_policy(a.policy)
    samples = with_embeddings(validation_keyframes(a.tasks.split(","), a.episodes, {"image_size": a.image_size},
                                                   pol.max_points), pol.embed)
    pred = predict_samples(pol.net, samples)
    err = action_errors(pred, [s["action"] for s in samples])
    rows = []
    for i, s in enumerate(samples):
        row = {"task": s["task"], "seed": s["seed"], "step": s["step"], "target": [round(float(x), 4) for x in s["action"]],
               "pred": [round(float(x), 4) for x in pred[i]],
               **{k: round(float(v[i]), 4) if k != "gripper_ok" else bool(v[i]) for k, v in err.items()}}
        if a.views:
            row["views"] = view_report(pol.net, s)
        rows.append(row)
    tasks = sorted({s["task"] for s in samples})
    res = {"all": summary(err), "tasks": {t: summary({k: v[[s["task"] == t for s in samples]] for k, v in err.items()})
                                          for t in tasks}, "samples": rows}
    if a.counterfactual:
        cf = colour_counterfactuals(pol, samples, pred)
        res["counterfactual"] = counterfactual_summary(cf)
        res["counterfactual_pairs"] = cf
    text = json.dumps(res, indent=1)
    if a.out:
        from pathlib import Path

        Path(a.out).write_text(text)
    print(json.dumps({k: res[k] for k in ("all", "tasks", "counterfactual") if k in res}, indent=1))


if __name__ == "__main__":
    main()
