"""insert_onto_square_peg: put the square ring onto the peg of the named colour.

The ring is a compound of 4 boxes around a square hole, with a small tab (a handle the gripper holds, so the
fingers never need to reach into the hole); three coloured square pegs stand in a row on a base. The expert
grasps the tab, brings the ring above the named peg with its yaw aligned to the peg's (a lifted approach),
slides it down the peg in a straight line (collisions ignored) and lets go.
Success: the ring's centre within a tolerance of the peg's axis and below the peg's top, nothing grasped.
"""

from __future__ import annotations

import numpy as np

from tgm.core.geometry import down_quat
from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import (
    add_parts,
    fold_gripper_yaw,
    gripper_target,
    held_offset,
    reserve_footprint,
    role_scale,
)
from tgm.sim.tasks._shapes import rot2
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

HOLE_HALF = 0.025
BAR_HALF = 0.01
RING_HH = 0.012
TAB_HALF = (0.018, 0.01, RING_HH)        # the handle, sticking out of the ring along its local +x
BASE_HALF = (0.045, 0.15, 0.01)
PEG_HALF = (0.012, 0.012, 0.035)
PEG_SPACING = 0.105
N_PEGS = 3
GRASP_BELOW_TOP = 0.004
XY_TOL = 0.015


def ring_parts() -> list[tuple]:
    h, b, hh = HOLE_HALF, BAR_HALF, RING_HH
    outer = h + 2 * b
    return [("box", (outer, b, hh), (0.0, h + b, 0.0)), ("box", (outer, b, hh), (0.0, -(h + b), 0.0)),
            ("box", (b, h, hh), (h + b, 0.0, 0.0)), ("box", (b, h, hh), (-(h + b), 0.0, 0.0)),
            ("box", TAB_HALF, (outer + TAB_HALF[0], 0.0, 0.0))]


class InsertOntoSquarePeg(Task):
    name = "insert_onto_square_peg"
    n_variations = len(COLOR_NAMES)

    def instructions(self, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [f"put the ring on the {c} spoke", f"slide the ring onto the {c} colored spoke",
                f"place the ring onto the {c} peg", f"insert the square ring onto the {c} peg",
                f"pick up the square and put it on the {c} spoke"]

    def build(self, world, rng, variation):
        color = COLOR_NAMES[variation]
        others = [c for c in COLOR_NAMES if c != color]
        picks = rng.choice(len(others), size=3, replace=False)
        peg_colors = [color, others[picks[0]], others[picks[1]]]
        rng.shuffle(peg_colors)
        ring_color = others[picks[2]]
        rs = role_scale(world, "receiver")
        ms = role_scale(world, "manipulated")
        bx, by = rng.uniform(0.13, 0.2), rng.uniform(-0.05, 0.05)
        byaw = rng.uniform(-0.35, 0.35)
        base_color = (0.55, 0.45, 0.35)
        self.base = add_parts(world, "peg_base", [("box", BASE_HALF, (0, 0, BASE_HALF[2]))], (bx, by, 0.0),
                              base_color, mass=0.0, yaw=byaw, role="receiver", scale=rs,
                              size=tuple(h * rs for h in BASE_HALF))
        self.base_yaw = byaw
        reserve_footprint(world, self.base)
        base_top = 2 * BASE_HALF[2] * rs
        self.pegs = {}
        for k, c in enumerate(peg_colors):
            ly = (k - (N_PEGS - 1) / 2) * PEG_SPACING
            xy = np.array([bx, by]) + rot2(byaw) @ np.array([0.0, ly])
            peg = add_parts(world, f"peg_{k}", [("box", PEG_HALF, (0, 0, 0))],
                            (xy[0], xy[1], base_top + PEG_HALF[2] * rs), COLORS[c], mass=0.0, yaw=byaw,
                            role="receiver", scale=rs, size=tuple(h * rs for h in PEG_HALF), semantic_color=True)
            if c == color:
                self.target_peg = peg
        # the ring lies on the table in front of the base, at a random yaw
        outer = (HOLE_HALF + 2 * BAR_HALF + 2 * TAB_HALF[0]) * ms
        for _ in range(500):
            rx, ry = rng.uniform(-0.1, 0.26), rng.uniform(-0.25, 0.25)
            ryaw = rng.uniform(-np.pi, np.pi)
            local = rot2(byaw).T @ (np.array([rx, ry]) - np.array([bx, by]))
            if abs(local[0]) < BASE_HALF[0] * rs + outer + 0.03 and abs(local[1]) < BASE_HALF[1] * rs + outer + 0.03:
                continue
            tab = np.array([rx, ry]) + rot2(ryaw) @ np.array([outer - TAB_HALF[0] * ms, 0.0])
            if world.reachable((tab[0], tab[1], 2 * RING_HH * ms - GRASP_BELOW_TOP),
                               down_quat(fold_gripper_yaw(ryaw))):
                break
        else:
            raise RuntimeError("could not place the ring")
        self.ring = add_parts(world, "square_ring", ring_parts(), (rx, ry, RING_HH * ms), COLORS[ring_color],
                              mass=0.05, yaw=ryaw, role="manipulated", scale=ms,
                              size=(HOLE_HALF * ms, BAR_HALF * ms, RING_HH * ms))

    def expert(self, world):
        hole, bar, hh = self.ring.size
        s = self.ring.scale
        p, q = world.pose(self.ring.name)
        ryaw = yaw_of(q)
        tab = p[:2] + rot2(ryaw) @ np.array([hole + 2 * bar + TAB_HALF[0] * s, 0.0])
        # the fingers close along the gripper's y axis: across the tab (the ring's local y)
        yield self.act((tab[0], tab[1], p[2] + hh - GRASP_BELOW_TOP), fold_gripper_yaw(ryaw), open_=False)
        off = held_offset(world, self.ring.name)
        pp, _ = world.pose(self.target_peg.name)
        peg_top = pp[2] + self.target_peg.size[2]
        base_top = peg_top - 2 * self.target_peg.size[2]
        # the tab points away from the row of pegs (either side), whichever needs less wrist rotation
        options = [self.base_yaw, self.base_yaw + np.pi]
        above, yaw = gripper_target(off, pp[:2], peg_top + hh + 0.015, options)
        yield self.act(above, yaw, open_=False)
        down, _ = gripper_target(off, pp[:2], base_top + hh + 0.008, options)
        yield self.act(down, yaw, open_=True, ignore_collisions=True)
        yield self.act((down[0], down[1], peg_top + 0.06), yaw, open_=True)

    def success(self, world):
        p, _ = world.pose(self.ring.name)
        pp, _ = world.pose(self.target_peg.name)
        peg_top = pp[2] + self.target_peg.size[2]
        around = np.linalg.norm(p[:2] - pp[:2]) < XY_TOL and p[2] < peg_top - 0.5 * self.ring.size[2]
        return bool(around and not world.grasped_objects())
