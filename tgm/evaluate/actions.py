"""Per-action records of an episode: what the policy asked for, what the expert would have done from the same
seed, and what the controller made of it (small: numbers only, no images).

Each action of an episode record's ``actions`` list holds ``position`` (m), ``euler`` (rad), ``gripper_open``,
``ignore_collisions``, the controller's outcome (``ik_failed``, ``reached``, ``error_m``), the grasp pose it
reached (``reached_position``, ``reached_euler``), the objects held after it, ``region_dist_m`` (the target's
distance outside the task's object region, 0 inside; ``Task.object_region``), the expert's keyframe of the same
index where the seed's expert plan has one (``expert``, with ``position_error_m`` and ``rotation_error_deg``), and
for an IK failure the reachability probe (``World.reachability_probe``: robust IK with restarts, symmetric yaw).
"""

from __future__ import annotations

import numpy as np

from tgm.core.action import Action
from tgm.core.geometry import quat_angle, quat_to_euler


def _r(v, nd: int = 4) -> list[float]:
    return [round(float(x), nd) for x in np.asarray(v, float).reshape(-1)]


def expert_plan(env, seed: int, max_actions: int) -> list[list[float]]:
    """The scripted expert's keyframes on ``seed``, empty when the task's expert fails on it. Kept on disk per
    (task, setting, seed, action cap, physics, simulator code), so the variants of a study, which share their
    seeds, replay it once; a replay (without rendering) leaves the env mid-episode, so reset it afterwards."""
    import inspect
    import json

    from tgm.core.io import atomic_write_text, cache_dir, hash_obj, sha256_file
    from tgm.core.stage import code_hash

    w = env.world
    key = hash_obj([env.task_name, env.perturbation, int(seed), int(max_actions), w.physics_hz, w.control_hz,
                    w.ik_iterations, code_hash("tgm.sim.env"), sha256_file(inspect.getfile(type(env.task)))])
    path = cache_dir("expert_plans") / f"{key}.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    plan = _replay_expert(env, seed, max_actions)
    atomic_write_text(path, json.dumps(plan))
    return plan


def _replay_expert(env, seed: int, max_actions: int) -> list[list[float]]:
    env.reset_state_only(int(seed))
    plan = []
    try:
        for action in env.expert_actions():
            plan.append(_r(action.to_array()))
            _, _, terminated, truncated, info = env.step(action, observe=False)
            if terminated or truncated or len(plan) >= max_actions:
                break
    except Exception:  # noqa: BLE001 - a reference the record can do without
        return []
    return plan


def region_distance(position, box) -> float:
    """Distance (m) from a point to an axis-aligned box (lo, hi); 0 inside."""
    p = np.asarray(position, float)
    lo, hi = box
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - p, p - hi))))


def action_record(world, action: Action, motion: dict, index: int, box, plan: list | None,
                  probe: bool) -> dict:
    """The record of one executed action (see the module docstring)."""
    pos, quat = world.robot.grasp_pose()
    rec = {"index": int(index), "position": _r(action.position), "euler": _r(action.euler),
           "gripper_open": bool(action.gripper_open), "ignore_collisions": bool(action.ignore_collisions),
           "ik_failed": bool(motion.get("ik_failed")), "reached": bool(motion.get("reached")),
           "error_m": None if not np.isfinite(motion.get("error_m", np.inf)) else round(float(motion["error_m"]), 4),
           "reached_position": _r(pos), "reached_euler": _r(quat_to_euler(quat)),
           "held": sorted(world.grasped_objects()),
           "region_dist_m": round(region_distance(action.position, box), 4)}
    if plan and index < len(plan):
        e = np.asarray(plan[index], float)
        rec["expert"] = {"position": _r(e[:3]), "euler": _r(e[3:6]), "gripper_open": bool(e[6] > 0.5),
                         "position_error_m": round(float(np.linalg.norm(np.asarray(action.position) - e[:3])), 4),
                         "rotation_error_deg": round(float(np.degrees(quat_angle(
                             action.quaternion, Action.from_array(e).quaternion))), 2)}
    if probe and rec["ik_failed"]:
        rec["reachability"] = world.reachability_probe(action.position, action.quaternion)
    return rec


def refresh_regions(records: list[dict]) -> list[dict]:
    """Records with ``object_region`` and each action's ``region_dist_m`` recomputed from the task's current
    ``object_region`` (the scene rebuilt from the record's seed and setting, not rendered)."""
    from tgm.sim.env import TgmEnv

    envs, out = {}, []
    for r in records:
        key = (r["task"], r.get("perturbation"))
        env = envs.get(key) or envs.setdefault(key, TgmEnv(r["task"], image_size=16, perturbation=key[1]))
        env.reset_state_only(int(r["seed"]))
        plan = r.get("expert_plan") or [a["expert"]["position"] for a in r.get("actions", []) if "expert" in a]
        box = env.task.object_region(env.world, plan or None)
        acts = [{**a, "region_dist_m": round(region_distance(a["position"], box), 4)} for a in r.get("actions", [])]
        out.append({**r, "actions": acts, "object_region": [[round(float(v), 4) for v in b] for b in box]})
    for env in envs.values():
        env.close()
    return out
