"""place_shape_in_shape_sorter: put the named shape into its matching hole of the shape sorter.

The sorter is a static hollow box whose top is built from boxes that leave four shaped holes (a 2x2 grid, in a
random arrangement per seed): a square (cube), a stepped circle (cylinder), a slot (rectangular block) and a
plus (cross). The holes follow the shapes' sizes plus a clearance, so MO-SIZE keeps every shape insertable; RO-
SIZE scales the sorter's height and margins. 3 or 4 shapes (random per seed) lie on the table. The expert grasps
the shape, brings it above its hole with a matching yaw (lifted approach), lowers it into the hole in a straight
line (collisions ignored) and lets go. Success: the named shape inside the sorter's volume, below the top,
nothing grasped.
"""

from __future__ import annotations

import numpy as np

from tgm.core.geometry import down_quat, wrap_angle
from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import (
    add_parts,
    fold_gripper_yaw,
    gripper_target,
    held_offset,
    plate_with_holes,
    reserve_footprint,
    role_scale,
)
from tgm.sim.tasks._shapes import rot2
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

SHAPE_HH = 0.022
CROSS_ARM = (0.04, 0.01)
SHAPES = {
    # parts (shape-local), rectangles of the matching hole (cx, cy, hx, hy) before clearance, yaw symmetry
    # order (0: any yaw), grasp point (local x; fingers close across the local y axis)
    "cube": ([("box", (0.018, 0.018, SHAPE_HH), (0, 0, 0))], [(0, 0, 0.018, 0.018)], 4, 0.0),
    "cylinder": ([("cyl", (0.018, SHAPE_HH), (0, 0, 0))], "circle", 0, 0.0),
    "rectangle": ([("box", (0.034, 0.014, SHAPE_HH), (0, 0, 0))], [(0, 0, 0.034, 0.014)], 2, 0.0),
    "cross": ([("box", (CROSS_ARM[0], CROSS_ARM[1], SHAPE_HH), (0, 0, 0)),
               ("box", (CROSS_ARM[1], CROSS_ARM[0], SHAPE_HH), (0, 0, 0))],
              [(0, 0, CROSS_ARM[0], CROSS_ARM[1]), (0, 0, CROSS_ARM[1], CROSS_ARM[0])], 4, 0.03),
}
SHAPE_NAMES = list(SHAPES)
COUNTS = (3, 4)
CLEARANCE = 0.005
WALL = 0.006
TOP = 0.006
SORTER_HH = 0.04
SORTER_COLOR_CHOICES = ("silver", "azure", "yellow", "orange", "white", "lime")
GRASP_BELOW_TOP = 0.006


def hole_rects(shape: str, s: float) -> list[tuple]:
    """The hole of ``shape`` at scale s in the shape's frame, as rectangles (cx, cy, hx, hy), clearance added."""
    spec = SHAPES[shape][1]
    if spec == "circle":
        r = SHAPES[shape][0][0][1][0] * s + CLEARANCE
        return [(0, 0, r, 0.5 * r), (0, 0, 0.5 * r, r), (0, 0, 0.87 * r, 0.87 * r)]
    return [(cx * s, cy * s, hx * s + CLEARANCE, hy * s + CLEARANCE) for cx, cy, hx, hy in spec]


class PlaceShapeInShapeSorter(Task):
    name = "place_shape_in_shape_sorter"
    n_variations = len(SHAPE_NAMES)     # the named shape; how many shapes lie on the table is layout

    def instructions(self, variation: int) -> list[str]:
        s = SHAPE_NAMES[variation]
        return [f"put the {s} in the shape sorter", f"pick up the {s} and put it in the sorter",
                f"place the {s} into its slot in the shape sorter", f"slot the {s} into the shape sorter",
                f"insert the {s} into the matching hole of the shape sorter"]

    def build(self, world, rng, variation):
        self.target = SHAPE_NAMES[variation]
        count = int(COUNTS[int(rng.integers(len(COUNTS)))])
        ms = role_scale(world, "manipulated")
        rs = role_scale(world, "receiver")
        # --- the sorter: holes on a 2x2 grid in a random arrangement
        holes = {n: hole_rects(n, ms) for n in SHAPE_NAMES}
        cell_hx = max(abs(r[0]) + r[2] for h in holes.values() for r in h) + 0.008
        cell_hy = max(abs(r[1]) + r[3] for h in holes.values() for r in h) + 0.008
        margin = 0.012 * rs
        hx, hy = 2 * cell_hx + margin, 2 * cell_hy + margin
        height = 2 * SORTER_HH * rs
        order = [SHAPE_NAMES[i] for i in rng.permutation(len(SHAPE_NAMES))]
        self.hole_centres = {}
        placed = []
        for k, n in enumerate(order):
            c = np.array([(1 if k % 2 else -1) * cell_hx, (1 if k // 2 else -1) * cell_hy])
            self.hole_centres[n] = c
            placed.append([(c[0] + r[0], c[1] + r[1], r[2], r[3]) for r in holes[n]])
        parts = [("box", (bx, by, TOP / 2), (cx, cy, height - TOP / 2))
                 for bx, by, cx, cy in plate_with_holes((hx, hy), placed)]
        wall_hh = (height - TOP) / 2
        parts += [("box", (hx, WALL / 2, wall_hh), (0, sy * (hy - WALL / 2), wall_hh)) for sy in (-1, 1)]
        parts += [("box", (WALL / 2, hy - WALL, wall_hh), (sx * (hx - WALL / 2), 0, wall_hh)) for sx in (-1, 1)]
        sx, sy = rng.uniform(0.15, 0.19), rng.uniform(-0.06, 0.06)
        self.sorter_yaw = float(rng.uniform(-0.2, 0.2))
        color = SORTER_COLOR_CHOICES[int(rng.integers(len(SORTER_COLOR_CHOICES)))]
        self.sorter = add_parts(world, "shape_sorter", parts, (sx, sy, 0.0), COLORS[color], mass=0.0,
                                yaw=self.sorter_yaw, role="receiver", scale=1.0, size=(hx, hy, height))
        self.sorter.scale = rs
        reserve_footprint(world, self.sorter)
        # --- the shapes on the table, clear of the sorter
        present = [self.target] + [n for n in rng.permutation(SHAPE_NAMES) if n != self.target][: count - 1]
        colors = rng.choice(len(COLOR_NAMES), size=len(present), replace=False)
        R = rot2(self.sorter_yaw)
        self.shapes = {}
        pts = []
        for n, ci in zip(present, colors):
            for _ in range(2000):
                p = np.array([rng.uniform(-0.12, 0.27), rng.uniform(-0.25, 0.25)])
                yaw = rng.uniform(-np.pi, np.pi)
                local = R.T @ (p - np.array([sx, sy]))
                if (abs(local[0]) < hx + 0.085 and abs(local[1]) < hy + 0.085) or \
                        any(np.linalg.norm(p - q) < 0.13 for q in pts):
                    continue
                g, gyaw = self._grasp(n, (p[0], p[1], SHAPE_HH * ms), yaw, ms)
                if world.reachable(g, down_quat(gyaw)):
                    break
            else:
                raise RuntimeError("could not place the shapes")
            pts.append(p)
            self.shapes[n] = add_parts(world, n, SHAPES[n][0], (p[0], p[1], SHAPE_HH * ms),
                                       COLORS[COLOR_NAMES[int(ci)]], mass=0.05, yaw=yaw,
                                       role="manipulated", scale=ms, size=(SHAPE_HH * ms,))

    @staticmethod
    def _grasp(shape: str, pos, yaw: float, scale: float) -> tuple[np.ndarray, float]:
        """Grasp point and act yaw for a shape lying at (pos, yaw): of the symmetric equivalents, the one whose
        wrist heading is nearest neutral (the fingers close across the shape's local y axis)."""
        sym = SHAPES[shape][2]
        options = [0.0] if sym == 0 else [yaw + 2 * np.pi * k / sym for k in range(sym)]
        heading = min(options, key=lambda h: abs(fold_gripper_yaw(h)))
        g = np.asarray(pos[:2]) + rot2(heading) @ np.array([SHAPES[shape][3] * scale, 0.0])
        return np.array([g[0], g[1], pos[2] + SHAPE_HH * scale - GRASP_BELOW_TOP]), fold_gripper_yaw(heading)

    def _hole_world(self, world, shape: str) -> np.ndarray:
        sp, _ = world.pose(self.sorter.name)
        return sp[:2] + rot2(self.sorter_yaw) @ self.hole_centres[shape]

    def expert(self, world):
        obj = self.shapes[self.target]
        hh = obj.size[0]
        p, q = world.pose(obj.name)
        g, gyaw = self._grasp(self.target, p, yaw_of(q), obj.scale)
        yield self.act(g, gyaw, open_=False)
        off = held_offset(world, obj.name)
        sym = SHAPES[self.target][2]
        if sym == 0:
            options = [yaw_of(world.pose(obj.name)[1])]
        else:
            options = [wrap_angle(self.sorter_yaw + 2 * np.pi * k / sym) for k in range(sym)]
        hole = self._hole_world(world, self.target)
        top = self.sorter.size[2]
        above, ayaw = gripper_target(off, hole, top + hh + 0.015, options)
        yield self.act(above, ayaw, open_=False)
        down, _ = gripper_target(off, hole, top + hh - 0.012, options)
        yield self.act(down, ayaw, open_=True, ignore_collisions=True)
        yield self.act((down[0], down[1], top + 0.1), ayaw, open_=True)

    def success(self, world):
        obj = self.shapes[self.target]
        p, _ = world.pose(obj.name)
        sp, _ = world.pose(self.sorter.name)
        hx, hy, height = self.sorter.size
        local = rot2(self.sorter_yaw).T @ (p[:2] - sp[:2])
        inside = abs(local[0]) < hx - WALL and abs(local[1]) < hy - WALL and p[2] < height - TOP - 0.004
        return bool(inside and not world.grasped_objects())
