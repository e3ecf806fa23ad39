"""sweep_to_dustpan_of_size (Table I "Sweep to Dustpan"): sweep the dirt into the tall or the short dustpan.

A small pile of dirt (five light cubes) lies on the table; two static dustpans face it from directions a right
angle apart, their mouths ``MOUTH_DIST`` from the pile. A dustpan is a floor sloping up gently from the table
(a ramp, so dirt slides onto it), a back wall and two side walls that leave the front ``LIP`` of the floor open
(so a brush wider than the pan can still reach in); the tall dustpan has a tall upright handle and tall walls,
the short one low walls and a stubby handle. The broom is a hand brush standing on its bristle block: an
upright handle on a block whose long side is the sweeping edge.

The expert grasps the handle from above (fingers closing along the block's long side), puts the block down
behind the pile with its long side across the line from the pile to the named dustpan (a lifted approach),
sweeps straight into the dustpan's mouth with the block held a few millimetres above the table (collisions
ignored) and sweeps once more behind any piece left outside (rare); the episode ends with the bristles in the
pan. Success (RLBench's condition): every dirt piece lies on the named dustpan.

Roles: the broom is ``manipulated`` (MO-*), the two dustpans are ``receivers`` (RO-*; RO-SIZE scales both by
the same factor, so the tall one stays the tall one). The dirt is neither: its size and colour stay.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLORS
from tgm.sim.tasks._shapes import add_shapes, rot2
from tgm.sim.tasks._bodies import (
    fold_gripper_yaw,
    gripper_target,
    held_offset,
    reserve_points,
)
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

SIZES = ("tall", "short")
# broom (local x: the sweeping direction; local y: the block's long side). Origin at the broom's centre of mass.
HEAD_HALF = (0.012, 0.045, 0.01)
HANDLE_HALF = (0.008, 0.008, 0.035)
BROOM_COM = 0.035            # origin above the bristles' underside
BROOM_MASS = 0.08
GRASP_Z = 0.075              # grasp point above the bristles' underside
BROOM_COLOR_CHOICES = ("red", "blue", "yellow", "orange", "lime", "cyan", "magenta", "azure", "violet", "rose")
# dustpan (local x: into the pan, the mouth at x = -DEPTH / 2; origin on the table at the floor's centre)
DEPTH = 0.09
INNER_HALF_W = 0.065
WALL = 0.006
LIP = 0.03                   # the front of the floor without side walls
SLOPE = 0.07                 # rad; the floor rises from the table at the mouth
FLOOR_T = 0.006
WALL_H = {"tall": 0.055, "short": 0.022}
DUSTPAN_COLOR_CHOICES = ("gray", "silver", "green", "navy", "teal", "olive", "purple", "maroon")
# dirt
N_DIRT = 5
DIRT_HALF = 0.006
DIRT_MASS = 0.004
PILE_R = 0.026               # dirt centres within this square half side of the pile's centre
DIRT_SPACING = 0.0175        # > the cubes' diagonal, so no two overlap at any yaw
DIRT_COLOR_CHOICES = ("black", "gray", "olive", "maroon")
# layout and expert
MOUTH_DIST = 0.1             # pile centre to a dustpan's mouth
SPREAD = np.pi / 2           # angle between the two dustpans' directions, seen from the pile
CLEARANCE = 0.004            # the bristles' underside above the table while sweeping
BEHIND = 0.012               # free space between the bristles and the dirt before a stroke
INTO_PAN = 0.022             # how far past the mouth the bristles' front goes


def broom_parts(s: float) -> list[tuple]:
    hx, hy, hz = (h * s for h in HEAD_HALF)
    kx, ky, kz = (h * s for h in HANDLE_HALF)
    c = BROOM_COM * s
    return [("box", (hx, hy, hz), (0.0, 0.0, hz - c)), ("box", (kx, ky, kz), (0.0, 0.0, 2 * hz + kz - c))]


def dustpan_parts(size: str, s: float) -> list[tuple]:
    d, w, t, lip = DEPTH * s, INNER_HALF_W * s, WALL * s, LIP * s
    h = WALL_H[size] * s
    # the floor: a box pitched about y whose top face passes just below the table at the mouth
    length = d + 0.01 * s
    top_mid_x = (d / 2 - length / 2)
    top_mid_z = -0.0005 + (top_mid_x + d / 2) * np.tan(SLOPE)
    normal = np.array([-np.sin(SLOPE), 0.0, np.cos(SLOPE)])
    floor_c = np.array([top_mid_x, 0.0, top_mid_z]) - normal * FLOOR_T * s / 2
    parts = [("box", (length / 2 / np.cos(SLOPE), w + t, FLOOR_T * s / 2), tuple(floor_c), (0.0, -SLOPE, 0.0))]
    back_x = d / 2 + t / 2
    parts.append(("box", (t / 2, w + t, h / 2), (back_x, 0.0, h / 2)))
    side_len = d - lip
    for sy in (-1, 1):
        parts.append(("box", (side_len / 2, t / 2, h / 2), (d / 2 - side_len / 2, sy * (w + t / 2), h / 2)))
    if size == "tall":     # an upright handle at the back
        ph = 0.17 * s
        parts.append(("box", (0.008 * s, 0.008 * s, ph / 2), (back_x + t / 2 + 0.008 * s, 0.0, ph / 2)))
    else:                  # a stubby handle sticking out at the back
        parts.append(("box", (0.03 * s, 0.01 * s, 0.005 * s), (back_x + t / 2 + 0.03 * s, 0.0, 0.012 * s)))
    return parts


class SweepToDustpanOfSize(Task):
    name = "sweep_to_dustpan_of_size"
    n_variations = len(SIZES)
    unsupported_factors: ClassVar[dict[str, str]] = {}   # every factor applies

    def instructions(self, variation: int) -> list[str]:
        s = SIZES[variation]
        return [f"sweep dirt to the {s} dustpan", f"sweep the dirt up into the {s} dustpan",
                f"use the broom to brush the dirt into the {s} dustpan",
                f"clean up the dirt with the broom and the {s} dustpan",
                f"grab the broom and sweep the dirt pile into the {s} dustpan"]

    # --- scene -------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        self.size_name = SIZES[variation]
        rs = world._role_scale("receiver")
        ms = world._role_scale("manipulated")
        self.pile = np.array([rng.uniform(-0.06, 0.0), rng.uniform(-0.04, 0.04)])
        beta = float(rng.uniform(-0.3, 0.3))
        dirs = [beta + SPREAD / 2, beta - SPREAD / 2]
        if rng.random() < 0.5:
            dirs.reverse()
        pan_colors = rng.choice(len(DUSTPAN_COLOR_CHOICES), 2, replace=False)
        self.dustpans, self.pan_dirs = {}, {}
        for size, phi, ci in zip(SIZES, dirs, pan_colors):
            u = np.array([np.cos(phi), np.sin(phi)])
            centre = self.pile + u * (MOUTH_DIST + DEPTH / 2 * rs)
            obj = add_shapes(world, f"dustpan_{size}", dustpan_parts(size, rs), (*centre, 0.0),
                             COLORS[DUSTPAN_COLOR_CHOICES[ci]], mass=0.0, yaw=phi, role="receiver", scale=rs,
                             size=(DEPTH * rs / 2, INNER_HALF_W * rs, WALL_H[size] * rs), friction=0.6)
            self.dustpans[size] = obj
            self.pan_dirs[size] = phi
        dirt_color = COLORS[DIRT_COLOR_CHOICES[int(rng.integers(len(DIRT_COLOR_CHOICES)))]]
        self.dirt = []
        offsets = self.sample_positions(rng, N_DIRT, DIRT_SPACING, x_range=(-PILE_R, PILE_R),
                                        y_range=(-PILE_R, PILE_R), max_tries=20000)
        for k, off in enumerate(offsets):
            q = pb.getQuaternionFromEuler([0, 0, rng.uniform(0, np.pi / 2)])
            obj = world.add_box(f"dirt_{k}", (DIRT_HALF,) * 3, (*(self.pile + off), DIRT_HALF), dirt_color,
                                mass=DIRT_MASS, orientation=q, friction=0.5, scalable=False)
            self.dirt.append(obj.name)
        # the broom stands behind the pile (on the robot's side), its long side roughly across
        back = beta + np.pi + rng.uniform(-0.4, 0.4)
        bxy = self.pile + np.array([np.cos(back), np.sin(back)]) * rng.uniform(0.11, 0.14)
        byaw = float(back + rng.uniform(-0.6, 0.6))
        bcolor = COLORS[BROOM_COLOR_CHOICES[int(rng.integers(len(BROOM_COLOR_CHOICES)))]]
        self.broom = add_shapes(world, "broom", broom_parts(ms), (*bxy, BROOM_COM * ms), bcolor, mass=BROOM_MASS,
                                yaw=byaw, role="manipulated", friction=1.0, scale=ms,
                                size=tuple(h * ms for h in HEAD_HALF))
        # keep COLOSSEUM's distractors off the pile and the lanes to both mouths
        pts = [tuple(self.pile)]
        for phi in dirs:
            u = np.array([np.cos(phi), np.sin(phi)])
            pts += [tuple(self.pile + u * t) for t in np.linspace(-0.06, MOUTH_DIST, 4)]
        reserve_points(world, "sweep_lane", pts)

    # --- success helpers ---------------------------------------------------------------------------------
    def _in_pan(self, world, name: str, size: str) -> bool:
        pan = self.dustpans[size]
        pp, pq = world.pose(pan.name)
        p, _ = world.pose(name)
        local = rot2(yaw_of(pq)).T @ (p[:2] - pp[:2])
        half_d, half_w, h = pan.size
        return bool(-half_d < local[0] < half_d and abs(local[1]) < half_w and p[2] < h)

    def dirt_in(self, world, size: str | None = None) -> int:
        size = size or self.size_name
        return sum(self._in_pan(world, n, size) for n in self.dirt)

    # --- expert ------------------------------------------------------------------------------------------
    def expert(self, world):
        broom = self.broom
        s = broom.scale
        p, q = world.pose(broom.name)
        yield self.act((p[0], p[1], p[2] - BROOM_COM * s + GRASP_Z * s), fold_gripper_yaw(yaw_of(q)),
                       open_=False)
        off = held_offset(world, broom.name)
        phi = self.pan_dirs[self.size_name]
        u = np.array([np.cos(phi), np.sin(phi)])
        pan = self.dustpans[self.size_name]
        pp, _ = world.pose(pan.name)
        mouth = pp[:2] - u * pan.size[0]
        z = CLEARANCE + BROOM_COM * s
        head_x = HEAD_HALF[0] * s

        def target(xy):
            return gripper_target(off, xy, z, [phi, phi + np.pi])

        # behind the pile, as the dirt lies now (its farthest piece back along the sweeping line)
        pts = np.array([world.pose(n)[0][:2] for n in self.dirt])
        back = float(np.min((pts - mouth) @ u))
        start = mouth + u * (back - DIRT_HALF - BEHIND - head_x)
        end = mouth + u * (INTO_PAN * pan.scale - head_x)
        pos, yaw = target(start)
        yield self.act(pos, yaw, open_=False)
        pos, yaw = target(end)
        yield self.act(pos, yaw, open_=False, ignore_collisions=True)
        for _ in range(2):   # a piece left outside the pan: sweep once more from behind it
            left = [n for n in self.dirt if not self._in_pan(world, n, self.size_name)]
            if not left:
                break
            pts = np.array([world.pose(n)[0][:2] for n in left])
            back = float(np.min((pts - mouth) @ u))
            lat = float(np.mean((pts - mouth) @ np.array([-u[1], u[0]])))
            lat = float(np.clip(lat, -0.5 * pan.size[1], 0.5 * pan.size[1]))
            side = np.array([-u[1], u[0]]) * lat
            pos, yaw = target(mouth + side + u * (back - DIRT_HALF - BEHIND - head_x))
            yield self.act(pos, yaw, open_=False)
            pos, yaw = target(mouth + side + u * (INTO_PAN * pan.scale - head_x))
            yield self.act(pos, yaw, open_=False, ignore_collisions=True)
        # the episode ends with the bristles in the pan, as RLBench's does: the stroke's end is the last frame,
        # so the keyframe heuristic sees it (a lift after a stroke of ~3 frames falls within the heuristic's
        # stopped buffer and hides the stroke's end), and no pinched piece rides out on a lift

    # --- success -----------------------------------------------------------------------------------------
    def success(self, world):
        return self.dirt_in(world) == len(self.dirt)
