"""Heuristic keyframe discovery (RLBench / PerAct ``keypoint_discovery``) and agreement with expert keyframes.

A frame ``i > 0`` is a keyframe when the gripper open state changes at ``i``, when the arm has stopped (all
joint velocities within ``stopping_delta`` of zero, the gripper state steady over frames i-2..i+1, and no
keyframe of the "stopped" kind in the last ``stopped_buffer`` frames), or when ``i`` is the last frame. As in
PerAct, when the last two keyframes are adjacent frames the second to last is dropped. ``min_gap`` (0 = off,
PerAct has none) additionally drops a stopped-keyframe candidate too close to the previous keyframe.
"""

from __future__ import annotations

import numpy as np


def discover_keyframes(gripper_open, joint_velocities, stopping_delta: float = 0.1, stopped_buffer: int = 4,
                       min_gap: int = 0, joints: slice | list[int] | None = None) -> np.ndarray:
    """Return the heuristic keyframe frame indices (int32, ascending, always ending with the last frame).

    ``gripper_open`` [T] (thresholded at 0.5), ``joint_velocities`` [T, J]; ``joints`` selects the arm joints
    whose velocities define "stopped" (default all).
    """
    g = np.asarray(gripper_open, dtype=np.float64) > 0.5
    qd = np.asarray(joint_velocities, dtype=np.float64)
    if qd.ndim == 1:
        qd = qd[:, None]
    if joints is not None:
        qd = qd[:, joints]
    t = len(g)
    if t == 0:
        return np.zeros(0, np.int32)
    keys: list[int] = []
    buffer = 0
    prev = g[0]
    for i in range(t):
        next_is_final = i == t - 2
        steady = (2 <= i < t - 2 and g[i] == g[i + 1] and g[i] == g[i - 1] and g[i - 2] == g[i - 1])
        small = bool(np.allclose(qd[i], 0.0, atol=stopping_delta))
        stopped = buffer <= 0 and small and not next_is_final and steady
        if stopped and min_gap > 0 and keys and i - keys[-1] < min_gap:
            stopped = False
        buffer = stopped_buffer if stopped else buffer - 1
        last = i == t - 1
        if i != 0 and (g[i] != prev or last or stopped):
            keys.append(i)
        prev = g[i]
    if len(keys) > 1 and keys[-1] - 1 == keys[-2]:
        keys.pop(-2)
    return np.asarray(keys, dtype=np.int32)


def discover_episode_keyframes(episode, **kwargs) -> np.ndarray:
    """``discover_keyframes`` on an Episode's gripper state and joint velocities."""
    return discover_keyframes(episode.gripper_open, episode.joint_velocities, **kwargs)


def keyframe_agreement(expert, heuristic, tolerance_frames: int = 2) -> dict:
    """Match heuristic keyframes to expert ones one-to-one within ``tolerance_frames`` (closest pairs first).

    Returns precision (matched / heuristic), recall (matched / expert), F1, the mean absolute and mean signed
    frame offset (heuristic - expert) of the matches, the match list and the unmatched frames of each side.
    """
    e = [int(x) for x in np.asarray(expert).reshape(-1)]
    h = [int(x) for x in np.asarray(heuristic).reshape(-1)]
    cands = sorted(((abs(hi - ei), ei_idx, hi_idx) for ei_idx, ei in enumerate(e) for hi_idx, hi in enumerate(h)
                    if abs(hi - ei) <= tolerance_frames))
    used_e, used_h, matches = set(), set(), []
    for _, ei_idx, hi_idx in cands:
        if ei_idx in used_e or hi_idx in used_h:
            continue
        used_e.add(ei_idx)
        used_h.add(hi_idx)
        matches.append((e[ei_idx], h[hi_idx]))
    matches.sort()
    m = len(matches)
    precision = m / len(h) if h else (1.0 if not e else 0.0)
    recall = m / len(e) if e else (1.0 if not h else 0.0)
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    offs = [hh - ee for ee, hh in matches]
    return {
        "precision": float(precision), "recall": float(recall), "f1": float(f1),
        "mean_abs_offset": float(np.mean(np.abs(offs))) if offs else float("nan"),
        "mean_offset": float(np.mean(offs)) if offs else float("nan"),
        "matched": m, "num_expert": len(e), "num_heuristic": len(h), "tolerance_frames": int(tolerance_frames),
        "matches": [list(p) for p in matches],
        "unmatched_expert": [e[i] for i in range(len(e)) if i not in used_e],
        "unmatched_heuristic": [h[i] for i in range(len(h)) if i not in used_h],
    }


def store_keyframe_agreement(demos_dir, tolerance_frames: int = 2, **discover_kwargs) -> dict:
    """Expert versus heuristic keyframes over a demo store: per-task means of precision / recall / F1 /
    offsets and the keyframe counts (JSON-able)."""
    from tgm.data.episodes import EpisodeStore

    store = EpisodeStore(demos_dir)
    per_task: dict[str, list[dict]] = {}
    for entry in store.entries():
        ep = store.load(entry, frames=False)
        r = keyframe_agreement(ep.keyframes, discover_episode_keyframes(ep, **discover_kwargs), tolerance_frames)
        per_task.setdefault(ep.task, []).append(r)
    out = {}
    for task, rs in per_task.items():
        out[task] = {k: float(np.nanmean([r[k] for r in rs])) if rs else float("nan")
                     for k in ("precision", "recall", "f1", "mean_abs_offset", "mean_offset", "num_expert",
                               "num_heuristic")}
        out[task]["episodes"] = len(rs)
    return {"tolerance_frames": int(tolerance_frames), "tasks": out}


__all__ = ["discover_keyframes", "discover_episode_keyframes", "keyframe_agreement", "store_keyframe_agreement"]
