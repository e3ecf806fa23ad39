"""Helpers shared by the tool-use tasks (drag_stick, hockey): grasping a stick by its handle, planning where the
held stick must go (through the measured grasp offset), footprints for layout sampling, and keeping
COLOSSEUM's distractors off the area a tool sweeps."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.core.geometry import wrap_angle
from tgm.sim.tasks._bodies import (
    fold_gripper_yaw,
    gripper_target,
    held_offset,
    reserve_points,
)
from tgm.sim.tasks._shapes import rot2
from tgm.sim.world import World, yaw_of

GRASP_BELOW_TOP = 0.005     # grasp frame below the stick's top face (the fingertips reach ~11 mm lower)
LIFT_Z = 0.12               # grasp-frame height of the lift keyframe after the grasp
HAND_HALF_WIDTH = 0.1       # the Panda hand's half extent along its closing axis


def handle_grasp(world: World, name: str, local_x: float, top_z: float) -> tuple[np.ndarray, float]:
    """Grasp pose (position, ``act`` yaw) on a stick lying on the table, at ``local_x`` along its long axis
    (its body x) and just below its top face ``top_z`` (height above the body origin): fingers close across
    the stick (the gripper's closing axis is its y, so the act yaw is the stick's yaw, folded)."""
    p, q = world.pose(name)
    yaw = yaw_of(q)
    xy = p[:2] + rot2(yaw) @ np.array([local_x, 0.0])
    z = p[2] + top_z - GRASP_BELOW_TOP
    return np.array([xy[0], xy[1], z]), fold_gripper_yaw(yaw)


def stick_pose_target(world: World, name: str, local_point, world_point, obj_z: float,
                      yaw_options) -> tuple[np.ndarray, float, float]:
    """Gripper target that puts the held stick's body point ``local_point`` (x, y in the stick frame) at the
    table point ``world_point`` with its origin at height ``obj_z`` and a yaw from ``yaw_options``. Options whose
    poses the arm cannot reach are skipped; of the rest the one with the wrist nearest neutral wins.
    Returns (gripper position, act yaw, stick yaw)."""
    off = held_offset(world, name)
    best = None
    for oy in yaw_options:
        centre = np.asarray(world_point, float) - rot2(oy) @ np.asarray(local_point, float)
        pos, act_yaw = gripper_target(off, centre, obj_z, [oy])
        cost = abs(wrap_angle(oy - off["dyaw"])) + 0.5 * abs(wrap_angle(oy - off["dyaw"] - off["gyaw"]))
        from tgm.core.geometry import down_quat

        if not world.reachable(pos, down_quat(act_yaw)):
            cost += 100.0
        if best is None or cost < best[0]:
            best = (cost, pos, act_yaw, float(oy))
    return best[1], best[2], best[3]


def footprint(center, yaw: float, half_x: float, half_y: float, margin: float = 0.0) -> np.ndarray:
    """Corners [4, 2] of a rotated rectangle grown by ``margin``."""
    c = np.asarray(center, float)[:2]
    hx, hy = half_x + margin, half_y + margin
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return c + local @ rot2(yaw).T


def rects_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex quadrilaterals given by their corners."""
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb_ = a @ axis, b @ axis
            if pa.max() < pb_.min() or pb_.max() < pa.min():
                return False
    return True


def inside_table(corners: np.ndarray, lo=(-0.15, -0.3), hi=(0.3, 0.3)) -> bool:
    return bool(np.all(corners >= np.asarray(lo)) and np.all(corners <= np.asarray(hi)))


def reserve_sweep(world: World, prefix: str, polygons, spacing: float = 0.06) -> None:
    """Keep distractors off the union of convex polygons (the area a tool and what it pushes sweep): marker
    points on a grid over each polygon (tgm.sim.perturb keeps distractors 6 cm from every registered body)."""
    pts = []
    for poly in polygons:
        poly = np.asarray(poly, float)
        lo, hi = poly.min(0), poly.max(0)
        nx = max(2, int(np.ceil((hi[0] - lo[0]) / spacing)) + 1)
        ny = max(2, int(np.ceil((hi[1] - lo[1]) / spacing)) + 1)
        for x in np.linspace(lo[0], hi[0], nx):
            for y in np.linspace(lo[1], hi[1], ny):
                if _in_convex(poly, np.array([x, y]), tol=spacing):
                    pts.append((x, y))
    reserve_points(world, prefix, pts)


def reserve_grasp(world: World, prefix: str, point, yaw: float, half_width: float = HAND_HALF_WIDTH) -> None:
    """Keep distractors clear of the hand's footprint at a top-down grasp: the Panda hand spans about 10 cm to
    either side of the grasp point along its closing axis (world y at yaw 0), well beyond the object grasped,
    and a tall distractor there would block the descent."""
    axis = np.array([-np.sin(yaw), np.cos(yaw)])
    p = np.asarray(point, float)[:2]
    reserve_points(world, prefix, [p + axis * t for t in np.linspace(-half_width, half_width, 5)])


def _in_convex(poly: np.ndarray, p: np.ndarray, tol: float = 0.0) -> bool:
    # a point within ``tol`` of the polygon counts (the grid is coarse): test against edges pushed out by tol
    sign = None
    n = len(poly)
    area = sum(poly[i, 0] * poly[(i + 1) % n, 1] - poly[(i + 1) % n, 0] * poly[i, 1] for i in range(n))
    orient = 1.0 if area > 0 else -1.0
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        e = b - a
        cross = orient * (e[0] * (p[1] - a[1]) - e[1] * (p[0] - a[0])) / max(np.linalg.norm(e), 1e-9)
        if cross < -tol:
            return False
        sign = cross
    return sign is not None


def hull(points) -> np.ndarray:
    """Convex hull (monotone chain) of 2-D points, counter-clockwise."""
    pts = sorted({(float(x), float(y)) for x, y in np.asarray(points, float)[:, :2]})
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def upright(quat, min_cos: float = 0.95) -> bool:
    return bool(np.array(pb.getMatrixFromQuaternion(list(quat))).reshape(3, 3)[2, 2] > min_cos)
