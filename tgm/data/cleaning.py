"""The five data-cleaning remedies of TGM-VLA Sec. III-A, each switchable and each reporting what it changed.

Keyframe-level remedies edit an episode's ``KeyframePlan`` (frames at which keyframes are reached and their
8D actions) before sampling, in this order:

1. ``ik_retreat``: a keyframe is *near the kinematic limits* when ``ik_feasible`` fails at the keyframe pose or
   at any of the six axis perturbations of size ``perturbation_m``; it is moved back along the demonstrated
   gripper path to the point ``alpha`` of the way (by arc length) from the previous keyframe (frame 0 for the
   first), taking that point's frame and orientation and keeping the keyframe's gripper / collision flags.
2. ``curvature_peak_keyframes`` (only for the configured tasks, e.g. wipe_desk): intermediate keyframes at the
   turning-angle peaks of the expert path between keyframes.
3. ``via_point_keyframes``: where the motion the robot executes between two consecutive targets collides
   (``segment_collides``), insert one collision-free via-point keyframe: the highest demonstrated frame in
   between whose two sub-segments are free, else a synthetic point lifted ``clearance_m`` (then 2x, 4x) above
   the higher end (at the midpoint, then above either end), attached to the nearest in-between frame.
4. ``clearance_offset``: target positions lower than ``min_height_m`` above the table top
   (``table_height_m``, z = 0 in our scenes) are raised by ``offset_m`` (0.8 cm). Applied last, so it also
   covers inserted keyframes (raising a point only moves it away from the table, so collision checks made
   before stay valid for the table).

The sample-level remedy runs after sampling:

5. ``motion_saliency_filter``: a demo-aug sample is kept only if the distance between the gripper position at
   its observation frame and its target keyframe position exceeds ``threshold_m``.

``ik_feasible(position, quat_xyzw) -> bool`` and ``segment_collides(p0, p1) -> bool`` are pluggable
(``Checkers``); the simulator provides PyBullet ones. Without a checker a remedy reports
``"skipped: no checker"``. Every report is a JSON-able dict ``{remedy, status, num_changed, changes, ...}``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tgm.config import (
    CleaningConfig,
    ClearanceOffsetConfig,
    CurvaturePeakConfig,
    IKRetreatConfig,
    MotionSaliencyConfig,
    ViaPointConfig,
)
from tgm.core.geometry import euler_to_quat, quat_to_euler
from tgm.core.types import Checkers

from .sampling import DEMO_AUG, SampleRef

EXPERT, VIA_POINT, CURVATURE_PEAK = "expert", "via_point", "curvature_peak"
REMEDIES = tuple(CleaningConfig.model_fields)   # the remedies' names (reports, metrics), in config order
CLEANING_COUNTS = ("on_straight_segments",)     # per-remedy counts beyond num_changed, summed over episodes


@dataclass
class KeyframePlan:
    """The keyframes of one episode as the replay uses them (after cleaning)."""
    frames: np.ndarray               # int64 [K] frame at which keyframe j is reached (strictly increasing)
    actions: np.ndarray              # float32 [K, 8] target actions (tgm.core.action layout)
    sources: list[str] = field(default_factory=list)   # "expert" | "via_point" | "curvature_peak"
    modified: list[str] = field(default_factory=list)  # "" or the remedies that changed the keyframe

    @classmethod
    def from_episode(cls, ep) -> "KeyframePlan":
        k = np.asarray(ep.keyframes, dtype=np.int64).reshape(-1)
        a = np.asarray(ep.keyframe_actions, dtype=np.float32).reshape(-1, 8)
        if k.shape[0] != a.shape[0]:
            raise ValueError(f"{k.shape[0]} keyframes but {a.shape[0]} keyframe actions")
        return cls(k.copy(), a.copy(), [EXPERT] * len(k), [""] * len(k))

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def copy(self) -> "KeyframePlan":
        return KeyframePlan(self.frames.copy(), self.actions.copy(), list(self.sources), list(self.modified))

    def insert(self, index: int, frame: int, action, source: str) -> None:
        self.frames = np.insert(self.frames, index, int(frame))
        self.actions = np.insert(self.actions, index, np.asarray(action, np.float32), axis=0)
        self.sources.insert(index, source)
        self.modified.insert(index, "")

    def mark(self, j: int, remedy: str) -> None:
        self.modified[j] = remedy if not self.modified[j] else f"{self.modified[j]},{remedy}"

    def to_dict(self) -> dict:
        return {"frames": self.frames.tolist(), "sources": list(self.sources), "modified": list(self.modified)}


def _report(remedy: str, status: str = "applied", changes: list | None = None, **extra) -> dict:
    changes = changes or []
    return {"remedy": remedy, "status": status, "num_changed": len(changes), "changes": changes, **extra}


def _r(x, nd: int = 4) -> list[float]:
    return [round(float(v), nd) for v in np.asarray(x).reshape(-1)]


def _positions(ep) -> np.ndarray:
    return np.asarray(ep.gripper_pose, dtype=np.float64)[:, :3]


def _quats(ep) -> np.ndarray:
    return np.asarray(ep.gripper_pose, dtype=np.float64)[:, 3:7]


def _start_position(ep, plan: KeyframePlan, j: int) -> tuple[np.ndarray, int]:
    """Position and frame the motion into keyframe j starts from."""
    if j == 0:
        return _positions(ep)[0], 0
    return plan.actions[j - 1, :3].astype(np.float64), int(plan.frames[j - 1])


def _gripper_before(ep, plan: KeyframePlan, j: int) -> float:
    return float(plan.actions[j - 1, 6]) if j > 0 else float(np.asarray(ep.gripper_open)[0] > 0.5)


# ------------------------------------------------------------------------------------------------ 1. IK retreat


def _perturbed(p: np.ndarray, d: float) -> list[np.ndarray]:
    out = [p]
    for axis in range(3):
        for s in (-1.0, 1.0):
            q = p.copy()
            q[axis] += s * d
            out.append(q)
    return out


def near_kinematic_limit(ik_feasible, position, quat, perturbation_m: float) -> tuple[bool, int]:
    """(near limit, number of failing probes) over the pose and its six axis perturbations."""
    q = np.asarray(quat, np.float64)
    fails = sum(0 if ik_feasible(p, q) else 1 for p in _perturbed(np.asarray(position, np.float64), perturbation_m))
    return fails > 0, fails


def path_point_at_fraction(positions: np.ndarray, f0: int, f1: int, alpha: float) -> tuple[np.ndarray, int]:
    """The point ``alpha`` of the way (arc length) along the path from frame f0 to f1, and its nearest frame."""
    seg = positions[f0:f1 + 1]
    if len(seg) < 2:
        return positions[f1].copy(), f1
    d = np.linalg.norm(np.diff(seg, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(d)])
    total = cum[-1]
    if total <= 0:
        return positions[f1].copy(), f1
    s = float(np.clip(alpha, 0.0, 1.0)) * total
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 2))
    t = (s - cum[i]) / d[i] if d[i] > 0 else 0.0
    point = seg[i] + t * (seg[i + 1] - seg[i])
    nearest = i if t < 0.5 else i + 1
    return point, f0 + nearest


def ik_retreat(ep, plan: KeyframePlan, cfg: IKRetreatConfig, ik_feasible=None) -> tuple[KeyframePlan, dict]:
    name = "ik_retreat"
    if not cfg.enabled:
        return plan, _report(name, "skipped: disabled")
    if ik_feasible is None:
        return plan, _report(name, "skipped: no checker")
    plan = plan.copy()
    pos = _positions(ep)
    quats = _quats(ep)
    changes, checked = [], 0
    for j in range(len(plan)):
        p = plan.actions[j, :3].astype(np.float64)
        q = np.asarray(euler_to_quat(plan.actions[j, 3:6]))
        checked += 1
        near, fails = near_kinematic_limit(ik_feasible, p, q, cfg.perturbation_m)
        if not near:
            continue
        _, f0 = _start_position(ep, plan, j)
        f1 = int(plan.frames[j])
        new_p, new_f = path_point_at_fraction(pos, f0, f1, cfg.alpha)
        new_f = int(np.clip(new_f, f0 + 1, f1))
        if f1 - f0 < 1 or np.linalg.norm(new_p - p) < 1e-9:
            changes.append({"keyframe": j, "frame": f1, "failing_probes": fails, "result": "unresolved: no approach"})
            continue
        new_q = quats[new_f]
        still, still_fails = near_kinematic_limit(ik_feasible, new_p, new_q, cfg.perturbation_m)
        plan.actions[j, :3] = new_p
        plan.actions[j, 3:6] = quat_to_euler(new_q)
        plan.frames[j] = new_f
        plan.mark(j, name)
        changes.append({"keyframe": j, "frame": f1, "new_frame": new_f, "failing_probes": fails,
                        "from": _r(p), "to": _r(new_p), "moved_m": round(float(np.linalg.norm(new_p - p)), 4),
                        "result": "retreated" if not still else f"retreated, still near limit ({still_fails} probes)"})
    return plan, _report(name, changes=changes, checked=checked, alpha=cfg.alpha)


# ------------------------------------------------------------------------------------ 2. curvature-peak keyframes


def turning_angles(path: np.ndarray, spacing_m: float, window_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``path`` [n,3] every ``spacing_m`` of arc length; return (arc positions, turning angle in
    degrees at each resampled point, between the chords to the points ``window_m`` before and after)."""
    d = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(d)])
    total = cum[-1]
    if total < 2 * window_m or len(path) < 3:
        return np.zeros(0), np.zeros(0)
    s = np.arange(0.0, total + 1e-12, spacing_m)
    res = np.stack([np.interp(s, cum, path[:, a]) for a in range(3)], axis=1)
    w = max(1, int(round(window_m / spacing_m)))
    ang = np.zeros(len(s))
    for i in range(w, len(s) - w):
        a, b = res[i] - res[i - w], res[i + w] - res[i]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na > 1e-9 and nb > 1e-9:
            ang[i] = np.degrees(np.arccos(np.clip(np.dot(a, b) / (na * nb), -1.0, 1.0)))
    return s, ang


def curvature_peaks(path: np.ndarray, min_angle_deg: float, spacing_m: float, window_m: float,
                    min_separation_m: float) -> list[tuple[int, float]]:
    """(path index, turning angle) of the curvature peaks of ``path``, strongest first, non-max suppressed and
    at least ``min_separation_m`` of arc length away from both ends and from each other."""
    s, ang = turning_angles(path, spacing_m, window_m)
    if s.size == 0:
        return []
    d = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(d)])
    total = cum[-1]
    cand = [i for i in range(1, len(s) - 1) if ang[i] >= min_angle_deg and ang[i] >= ang[i - 1] and ang[i] >= ang[i + 1]
            and min_separation_m <= s[i] <= total - min_separation_m]
    cand.sort(key=lambda i: -ang[i])
    chosen: list[int] = []
    for i in cand:
        if all(abs(s[i] - s[c]) >= min_separation_m for c in chosen):
            chosen.append(i)
    out = []
    for i in chosen:
        idx = int(np.argmin(np.abs(cum - s[i])))
        out.append((idx, float(ang[i])))
    return out


def curvature_peak_keyframes(ep, plan: KeyframePlan, cfg: CurvaturePeakConfig) -> tuple[KeyframePlan, dict]:
    name = "curvature_peaks"
    if not cfg.enabled:
        return plan, _report(name, "skipped: disabled")
    if ep.task not in cfg.tasks:
        return plan, _report(name, f"skipped: task {ep.task!r} not in {list(cfg.tasks)}")
    pos, quats = _positions(ep), _quats(ep)
    found = []  # (angle, segment j, frame)
    for j in range(len(plan)):
        _, f0 = _start_position(ep, plan, j)
        f1 = int(plan.frames[j])
        if f1 - f0 < 2:
            continue
        for idx, angle in curvature_peaks(pos[f0:f1 + 1], cfg.min_angle_deg, cfg.spacing_m, cfg.window_m,
                                          cfg.min_separation_m):
            frame = f0 + idx
            if f0 < frame < f1:
                found.append((angle, j, frame))
    found.sort(key=lambda x: -x[0])
    found = found[:max(0, int(cfg.max_points))]
    plan = plan.copy()
    changes = []
    # insert from the last position backwards so earlier segment indices stay valid
    for angle, j, frame in sorted(found, key=lambda x: -x[2]):
        if frame in set(plan.frames.tolist()):
            continue
        idx = int(np.searchsorted(plan.frames, frame))
        action = np.concatenate([pos[frame], quat_to_euler(quats[frame]),
                                 [_gripper_before(ep, plan, idx), plan.actions[idx, 7]]]).astype(np.float32)
        plan.insert(idx, frame, action, CURVATURE_PEAK)
        changes.append({"frame": frame, "before_keyframe": j, "angle_deg": round(angle, 1), "position": _r(pos[frame]),
                        "straight": bool(action[7] > 0.5)})
    changes.sort(key=lambda c: c["frame"])
    # a peak on a straight (collision-ignoring) segment is shape the keyframes miss; on a planned segment it is a
    # corner of the lifted approach, which the controller reproduces from the segment's ends anyway
    return plan, _report(name, changes=changes, on_straight_segments=sum(c["straight"] for c in changes))


# ------------------------------------------------------------------------------------------ 3. via-point keyframes


def via_point_keyframes(ep, plan: KeyframePlan, cfg: ViaPointConfig,
                        segment_collides=None) -> tuple[KeyframePlan, dict]:
    name = "via_points"
    if not cfg.enabled:
        return plan, _report(name, "skipped: disabled")
    if segment_collides is None:
        return plan, _report(name, "skipped: no checker")
    pos, quats = _positions(ep), _quats(ep)
    src = plan
    plan = plan.copy()
    changes, inserts = [], []
    for j in range(len(src)):
        p0, f0 = _start_position(ep, src, j)
        p1, f1 = src.actions[j, :3].astype(np.float64), int(src.frames[j])
        if not segment_collides(p0, p1):
            continue
        between = list(range(f0 + 1, f1))
        if not between:
            changes.append({"keyframe": j, "result": "unresolved: no frame between the keyframes"})
            continue
        chosen, how = None, None
        order = sorted(between, key=lambda f: (-pos[f, 2], abs(f - (f0 + f1) / 2)))
        if len(order) > cfg.max_candidates:
            keep = np.linspace(0, len(order) - 1, cfg.max_candidates).round().astype(int)
            order = [order[i] for i in sorted(set(keep.tolist()))]
        for f in order:
            v = pos[f]
            if not segment_collides(p0, v) and not segment_collides(v, p1):
                chosen, how = (v, f), "demonstrated"
                break
        if chosen is None:
            top = max(p0[2], p1[2])
            for mult in (1.0, 2.0, 4.0):
                for xy in ((p0[:2] + p1[:2]) / 2, p0[:2], p1[:2]):
                    v = np.array([xy[0], xy[1], top + mult * cfg.clearance_m])
                    if not segment_collides(p0, v) and not segment_collides(v, p1):
                        f = between[int(np.argmin(np.linalg.norm(pos[between] - v, axis=1)))]
                        chosen, how = (v, f), f"lifted {mult * cfg.clearance_m:.3f} m"
                        break
                if chosen is not None:
                    break
        if chosen is None:
            changes.append({"keyframe": j, "from": _r(p0), "to": _r(p1), "result": "unresolved: no free via-point"})
            continue
        v, f = chosen
        action = np.concatenate([v, quat_to_euler(quats[f]), [_gripper_before(ep, src, j), src.actions[j, 7]]])
        inserts.append((j, f, action.astype(np.float32)))
        changes.append({"keyframe": j, "frame": f, "from": _r(p0), "to": _r(p1), "via": _r(v), "result": how})
    for j, f, action in sorted(inserts, key=lambda x: -x[0]):
        plan.insert(j, f, action, VIA_POINT)
    return plan, _report(name, changes=changes, segments_checked=len(src))


# -------------------------------------------------------------------------------------------- 4. clearance offset


def clearance_offset(ep, plan: KeyframePlan, cfg: ClearanceOffsetConfig) -> tuple[KeyframePlan, dict]:
    name = "clearance_offset"
    if not cfg.enabled:
        return plan, _report(name, "skipped: disabled")
    plan = plan.copy()
    changes = []
    limit = cfg.table_height_m + cfg.min_height_m
    for j in range(len(plan)):
        z = float(plan.actions[j, 2])
        if z < limit:
            plan.actions[j, 2] = z + cfg.offset_m
            plan.mark(j, name)
            changes.append({"keyframe": j, "frame": int(plan.frames[j]), "z": round(z, 4),
                            "new_z": round(z + cfg.offset_m, 4)})
    return plan, _report(name, changes=changes, min_height_m=cfg.min_height_m, offset_m=cfg.offset_m)


# ------------------------------------------------------------------------------------ 5. motion-saliency filter


def motion_saliency_filter(samples: Sequence[SampleRef], gripper_positions, target_positions,
                           cfg: MotionSaliencyConfig) -> tuple[list[SampleRef], dict]:
    """Keep every non-demo-aug sample and the demo-aug ones with ``|p(frame) - p(target)| > threshold_m``."""
    name = "motion_saliency"
    samples = list(samples)
    if not cfg.enabled:
        return samples, _report(name, "skipped: disabled")
    gp = np.asarray(gripper_positions, np.float64)
    tp = np.asarray(target_positions, np.float64)
    kept, removed = [], []
    for s in samples:
        if s.kind != DEMO_AUG:
            kept.append(s)
            continue
        dist = float(np.linalg.norm(gp[s.frame, :3] - tp[s.target_keyframe, :3]))
        if dist > cfg.threshold_m:
            kept.append(s)
        else:
            removed.append({"frame": s.frame, "target": s.target_keyframe, "distance_m": round(dist, 4)})
    return kept, _report(name, changes=removed, threshold_m=cfg.threshold_m,
                         demo_aug_before=sum(1 for s in samples if s.kind == DEMO_AUG),
                         demo_aug_after=sum(1 for s in kept if s.kind == DEMO_AUG))


# ---------------------------------------------------------------------------------------------------- pipeline


def clean_keyframes(ep, cfg: CleaningConfig, checkers: Checkers | None = None) -> tuple[KeyframePlan, list[dict]]:
    """Run remedies 1-4 on an episode's expert keyframes; return the plan and one report per remedy (each with
    the ``seconds`` the remedy took)."""
    checkers = checkers or Checkers()
    plan = KeyframePlan.from_episode(ep)
    reports = []
    steps = ((ik_retreat, cfg.ik_retreat, (checkers.ik_feasible,)),
             (curvature_peak_keyframes, cfg.curvature_peaks, ()),
             (via_point_keyframes, cfg.via_points, (checkers.segment_collides,)),
             (clearance_offset, cfg.clearance_offset, ()))
    for remedy, remedy_cfg, extra in steps:
        t0 = time.perf_counter()
        plan, r = remedy(ep, plan, remedy_cfg, *extra)
        r["seconds"] = time.perf_counter() - t0     # the remedy's own time, its checker queries included
        reports.append(r)
    if np.any(np.diff(plan.frames) <= 0):
        raise AssertionError(f"cleaning produced non-increasing keyframe frames {plan.frames.tolist()}")
    return plan, reports


__all__ = ["Checkers", "KeyframePlan", "EXPERT", "VIA_POINT", "CURVATURE_PEAK", "near_kinematic_limit",
           "path_point_at_fraction", "ik_retreat", "turning_angles", "curvature_peaks", "curvature_peak_keyframes",
           "via_point_keyframes", "clearance_offset", "motion_saliency_filter", "clean_keyframes"]
