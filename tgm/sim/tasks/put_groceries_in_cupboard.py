"""put_groceries_in_cupboard: put the named grocery item into the open cupboard.

Six groceries of distinct shapes and colours (boxes and cans: crackers, sugar, spam, soup, mustard, coffee);
each episode sets the named one and two others on the table in front of a tall cupboard (a static body: plinth
floor, back, two sides and a roof, open at the front, which faces the robot). The expert grasps the named item
from above, carries it to a point in front of the opening, slides it in on a straight path (descending to just
above the cupboard's floor), lets go and backs out the way it came. The cupboard is tall enough for the wrist
and forearm of a top-down grasp to enter with the item. Success (RLBench's condition: the item is detected
inside the cupboard): the named item lies inside the cupboard's interior and nothing is grasped.

Variations: which item (6).
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.core.geometry import down_quat, euler_to_quat
from tgm.sim.tasks._bodies import (
    add_parts,
    fold_gripper_yaw,
    role_scale,
)
from tgm.sim.tasks._shapes import rot2
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

# name -> (shape, dims, colour); boxes: half extents with the narrow side along the local y (the gripper
# closes across it), cans: (radius, half height)
GROCERIES = {
    "crackers": ("box", (0.048, 0.021, 0.045), (0.95, 0.45, 0.05)),
    "sugar": ("box", (0.03, 0.02, 0.04), (0.96, 0.96, 0.93)),
    "spam": ("box", (0.04, 0.024, 0.022), (0.1, 0.25, 0.7)),
    "soup": ("cyl", (0.024, 0.036), (0.85, 0.08, 0.08)),
    "mustard": ("cyl", (0.019, 0.045), (1.0, 0.85, 0.05)),
    "coffee": ("cyl", (0.028, 0.028), (0.36, 0.2, 0.1)),
}
ITEM_NAMES = list(GROCERIES)
N_ON_TABLE = 3
HAND_CLEAR = 0.13           # groceries this far apart (plus the other's radius): the hand (0.2 m wide) fits
ITEM_MASS = 0.06

# cupboard: interior (depth along local x, width along local y, height above the floor), before RO-SIZE, and
# the least interior that still takes a scaled item, the hand and a top-down wrist
INNER = (0.18, 0.34, 0.34)
MIN_INNER = (0.16, 0.28, 0.32)
WALL = 0.01
FLOOR_Z = 0.22             # the cupboard hangs above the table (as RLBench's wall cupboard), on two back posts
POST = 0.012
CUPBOARD_COLOR = (0.85, 0.8, 0.7)
GRASP_BELOW_TOP = 0.012
# the hand tilts this far (rad) from pointing down towards its heading: the wrist and forearm then stay behind and
# below the hand, so the item goes in under a roof a top-down wrist would hit
PITCH = -0.6
SLIDE_GAP = 0.012          # the item's bottom above the cupboard's floor when it is let go
INSIDE_MARGIN = 0.03       # the item's outer face at least this far inside the front plane
BACK_OUT = 0.12            # how far the open gripper backs out of the cupboard (rising 4 cm)


def cupboard_parts(d: float, w: float, h: float) -> list[tuple]:
    """Boxes of an open-front wall cupboard with interior d x w x h (metres; origin on the table under the middle
    of the interior, the opening facing local -x): a floor board at FLOOR_Z, back, two sides, a roof, and two
    posts under its back corners."""
    hx, hy, x0 = (d + WALL) / 2, w / 2 + WALL, WALL / 2
    z0 = FLOOR_Z
    return [
        ("box", (hx, hy, WALL / 2), (x0, 0.0, z0 - WALL / 2)),                          # floor board
        ("box", (WALL / 2, hy, h / 2), (d / 2 + WALL / 2, 0.0, z0 + h / 2)),            # back
        ("box", (hx, WALL / 2, h / 2), (x0, w / 2 + WALL / 2, z0 + h / 2)),             # left side
        ("box", (hx, WALL / 2, h / 2), (x0, -(w / 2 + WALL / 2), z0 + h / 2)),          # right side
        ("box", (hx, hy, WALL / 2), (x0, 0.0, z0 + h + WALL / 2)),                      # roof
        ("box", (POST, POST, (z0 - WALL) / 2), (d / 2 + WALL - POST, hy - POST, (z0 - WALL) / 2)),
        ("box", (POST, POST, (z0 - WALL) / 2), (d / 2 + WALL - POST, -(hy - POST), (z0 - WALL) / 2)),
    ]


def tilted(yaw: float) -> tuple[float, float, float]:
    """Euler angles of the expert's grasp frame: pointing down, tilted by PITCH towards the heading ``yaw``."""
    return (np.pi, PITCH, float(yaw))


def first_reachable(world, pos, yaw: float, shifts, back) -> np.ndarray:
    """The first of ``pos`` shifted by (d along ``back``, dz) for (d, dz) in ``shifts`` that the arm's IK reaches
    with the tilted grasp frame (``pos`` itself when none does: the motion layer then reports the failure)."""
    q = euler_to_quat(tilted(yaw))
    for d, dz in shifts:
        cand = np.asarray(pos, float) + np.array([d * back[0], d * back[1], dz])
        if world.reachable(cand, q):
            return cand
    return np.asarray(pos, float)


def shape_points(obj) -> np.ndarray:
    """Points on a grocery's hull in its own frame: a box's corners, a can's two rims."""
    if obj.kind == "box":
        hx, hy, hz = obj.size
        return np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    r, hh = obj.size
    th = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.stack([r * np.cos(th), r * np.sin(th)], 1)
    return np.concatenate([np.c_[ring, np.full(16, -hh)], np.c_[ring, np.full(16, hh)]])


def item_height(name: str) -> float:
    shape, dims, _ = GROCERIES[name]
    return 2 * dims[2] if shape == "box" else 2 * dims[1]


def item_footprint(name: str) -> float:
    """Radius of the item's footprint (any yaw)."""
    shape, dims, _ = GROCERIES[name]
    return float(np.hypot(dims[0], dims[1])) if shape == "box" else float(dims[0])


class PutGroceriesInCupboard(Task):
    name = "put_groceries_in_cupboard"
    n_variations = len(ITEM_NAMES)

    def instructions(self, variation: int) -> list[str]:
        n = ITEM_NAMES[variation]
        return [f"put the {n} in the cupboard", f"pick up the {n} and place it in the cupboard",
                f"move the {n} to the cupboard", f"put away the {n} in the cupboard",
                f"place the {n} into the open cupboard"]

    def build(self, world, rng, variation):
        self.target = ITEM_NAMES[variation]
        self.targets = [self.target]     # moving another grocery is a wrong-object choice
        rs = role_scale(world, "receiver")
        ms = role_scale(world, "manipulated")
        d, w, h = (max(a * rs, b) for a, b in zip(INNER, MIN_INNER))
        self.inner = (d, w, h)
        others = [n for n in ITEM_NAMES if n != self.target]
        picks = [others[i] for i in rng.choice(len(others), N_ON_TABLE - 1, replace=False)]
        names = [self.target, *picks]
        rng.shuffle(names)
        for _ in range(100):     # a cupboard pose, then the groceries before it; a new cupboard pose if they don't fit
            layout = self._layout(world, rng, names, d, ms)
            if layout is not None:
                break
        else:
            raise RuntimeError("could not lay out the cupboard and the groceries")
        (cx, cy, cyaw), poses = layout
        self.cupboard = add_parts(world, "cupboard", cupboard_parts(d, w, h), (cx, cy, 0.0), CUPBOARD_COLOR,
                                  mass=0.0, yaw=cyaw, role="receiver", size=(d / 2, w / 2, h))
        self.items = {}
        for n, (p, yaw) in zip(names, poses):
            shape, dims, color = GROCERIES[n]
            q = pb.getQuaternionFromEuler([0, 0, yaw])
            if shape == "box":
                obj = world.add_box(n, dims, (p[0], p[1], dims[2]), color, mass=ITEM_MASS, orientation=q,
                                    role="manipulated")
            else:
                obj = world.add_cylinder(n, dims[0], dims[1], (p[0], p[1], dims[1]), color, mass=ITEM_MASS,
                                         orientation=q, role="manipulated")
            self.items[n] = obj

    def _layout(self, world, rng, names, d: float, ms: float):
        """Sample the cupboard's pose (its front plane at x = 0.1-0.14 m, to one side of the centre line) and the
        groceries' table poses before it, a hand's width apart and graspable; None when they don't fit."""
        front = rng.uniform(0.1, 0.14)
        side = 1.0 if rng.random() < 0.5 else -1.0
        cyaw = float(rng.uniform(-0.3, 0.3))
        cx, cy = front + d / 2, side * rng.uniform(0.04, 0.12)
        cxy, R = np.array([cx, cy]), rot2(cyaw)
        poses, placed = [], []
        for n in names:
            shape = GROCERIES[n][0]
            r = item_footprint(n) * ms
            top = item_height(n) * ms
            for _ in range(300):
                p = np.array([rng.uniform(-0.13, 0.2), rng.uniform(-0.27, 0.27)])
                if (R.T @ (p - cxy))[0] > -d / 2 - 0.04 - r:
                    continue      # under or beside the cupboard: on the table before it
                if any(np.linalg.norm(p - q) < max(r + rq + 0.05, HAND_CLEAR + rq) for q, rq in placed):
                    continue
                yaw = cyaw + float(rng.uniform(-0.6, 0.6)) + (np.pi if rng.random() < 0.5 else 0.0)
                if world.reachable((p[0], p[1], top - GRASP_BELOW_TOP * ms),
                                   down_quat(self.grasp_yaw(shape, yaw, cyaw))):
                    break
            else:
                return None
            placed.append((p, r))
            poses.append((p, yaw))
        return (cx, cy, cyaw), poses

    def _half_height(self, obj) -> float:
        return float(obj.size[2] if obj.kind == "box" else obj.size[1])

    def expert(self, world):
        obj = self.items[self.target]
        p, q = world.pose(obj.name)
        hh = self._half_height(obj)
        cp, cq = world.pose(self.cupboard.name)
        cyaw = yaw_of(cq)
        R = rot2(cyaw)
        u, back = R @ np.array([1.0, 0.0]), R @ np.array([-1.0, 0.0])    # into the cupboard / out of it
        d, _, _ = self.inner
        # pick from above (the wrist at the heading nearest the cupboard's that grasps across a box's narrow side)
        gyaw = self.grasp_yaw("box" if obj.kind == "box" else "cyl", yaw_of(q), cyaw)
        yield self.act((p[0], p[1], p[2] + hh - GRASP_BELOW_TOP * obj.scale), gyaw, open_=False)
        # where the item sits in the grasp frame; on the way to the cupboard the hand tilts by PITCH towards it
        # (heading cyaw) and the item tilts with it: place the tilted item's lowest point just above the floor
        # and its outer extent inside the front plane
        gp, gq = world.robot.grasp_pose()
        op, oq = world.pose(obj.name)
        inv_p, inv_q = pb.invertTransform(list(gp), list(gq))
        local_p, local_q = pb.multiplyTransforms(inv_p, inv_q, list(op), list(oq))
        tq = euler_to_quat(tilted(cyaw))
        _, item_q = pb.multiplyTransforms([0, 0, 0], tq, local_p, local_q)
        rot = np.array(pb.getMatrixFromQuaternion(item_q)).reshape(3, 3)
        pts = shape_points(obj) @ rot.T
        z_low = float(pts[:, 2].min())
        along = pts[:, :2] @ u
        ext_in, ext_out = float(along.max()), float(-along.min())
        lx = -d / 2 + INSIDE_MARGIN + ext_out
        lx = min(lx, d / 2 - 0.005 - ext_in)
        floor = cp[2] + FLOOR_Z
        centre = np.array([*(np.array(cp[:2]) + R @ np.array([lx, 0.0])), floor + SLIDE_GAP - z_low])
        slide = centre - np.array(pb.getMatrixFromQuaternion(tq)).reshape(3, 3) @ np.array(local_p)
        # in front of the opening: the item clear of the front plane, a centimetre higher
        pre = slide + np.array([*((lx + d / 2 + ext_in + 0.02) * back), 0.01])
        # PyBullet's IK is local and misses some poses the arm can take: of a few equivalent keyframes (a little
        # higher, a little further out or in), the expert takes the first the IK reaches
        pre = first_reachable(world, pre, cyaw, [(0.0, dz) for dz in (0.0, 0.015, 0.03)]
                              + [(0.02, dz) for dz in (0.0, 0.015, 0.03)], back)
        yield self.act(pre, euler=tilted(cyaw), open_=False)
        slide = first_reachable(world, slide, cyaw, [(0.0, 0.0), (0.0, 0.004), (0.01, 0.0), (-0.01, 0.0),
                                                     (0.01, 0.004)], back)
        yield self.act(slide, euler=tilted(cyaw), open_=True, ignore_collisions=True)
        out = slide + np.array([*(BACK_OUT * back), 0.04])
        out = first_reachable(world, out, cyaw, [(0.0, 0.0), (0.0, 0.02), (0.02, 0.0), (0.02, 0.02),
                                                 (-0.02, 0.0)], back)
        yield self.act(out, euler=tilted(cyaw), open_=True, ignore_collisions=True)

    @staticmethod
    def grasp_yaw(shape: str, item_yaw: float, cyaw: float) -> float:
        """A box is grasped across its narrow side (its local y), a can at the cupboard's heading; of the two
        equivalent headings of a box grasp, the one nearer the cupboard's (the hand then tilts towards it)."""
        if shape != "box":
            return float(cyaw)
        return float(cyaw + fold_gripper_yaw(item_yaw - cyaw))

    def in_cupboard(self, world, name: str) -> bool:
        p, _ = world.pose(name)
        cp, cq = world.pose(self.cupboard.name)
        lp = rot2(yaw_of(cq)).T @ (p[:2] - cp[:2])
        d, w, h = self.inner
        return bool(-d / 2 < lp[0] < d / 2 and abs(lp[1]) < w / 2 and FLOOR_Z < p[2] - cp[2] < FLOOR_Z + h)

    def success(self, world):
        return self.in_cupboard(world, self.items[self.target].name) and not world.grasped_objects()
