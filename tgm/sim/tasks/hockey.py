"""hockey: grasp the hockey stick and strike the puck into the named goal (the left or the right one).

Two goals (three low walls each, open towards the puck) stand at the far side of the table, one on the robot's
left (+y) and one on its right; a flat puck lies in front of them and an L-shaped hockey stick (a shaft with a
blade at its far end) lies at the side. The puck is 1.6 cm tall, so the blade has to pass a few millimetres
above the table: the expert's stroke holds the blade's underside ``STRIKE_CLEARANCE`` (3 mm) above the table,
the low trajectory point that the clearance offset of Sec. III-A (0.8 cm) exists for; a predicted stroke a
few millimetres lower drives the blade into the table.

The expert grasps the shaft near its handle (fingers across it), lifts the stick, lowers it behind the puck
with the blade's face square to the line from the puck to the named goal, and strikes: one straight, fast
stroke (``ignore_collisions``) that stops with the blade just short of the goal mouth, so the puck leaves the
blade and slides on into the goal. It then lifts the stick away: five keyframes. The stroke is planned from
the grasp as measured after closing. Success (RLBench's condition, a sensor inside the goal): the puck has
crossed the named goal's mouth by at least its radius (or reached the back of a goal that RO-SIZE made too
shallow for that), lies between the goal's side walls and rests on the
table.

Variations: the goal side (left / right). Roles: the stick and the puck are ``manipulated`` (MO-*), the two goals
the ``receiver`` (RO-*; RO-SIZE scales them, which the expert and the success check read back). The area the
stick and the puck sweep, and the hand's footprint at the grasp, are kept free of COLOSSEUM's distractors.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import add_parts, role_scale
from tgm.sim.tasks._shapes import rot2
from tgm.sim.tasks._tool_util import (
    LIFT_Z,
    footprint,
    handle_grasp,
    hull,
    inside_table,
    rects_overlap,
    reserve_grasp,
    reserve_sweep,
    stick_pose_target,
)
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

SIDES = ("left", "right")          # the robot faces +x: left is +y
# the stick, in its body frame (origin at the shaft's centre, on its mid-height): shaft along x, blade at +x
SHAFT_HALF = (0.075, 0.007, 0.012)
BLADE_HALF = (0.006, 0.036, 0.008)
BLADE_Y = 0.029                    # blade centre beside the shaft (it spans y in [-0.007, 0.065])
GRIP_FROM_END = 0.04               # grasp point from the handle end (-x)
PUCK_R, PUCK_HH = 0.025, 0.008
PUCK_FRICTION = 0.25
GOAL_IN_HALF = 0.065               # half the mouth's inner width
GOAL_DEPTH = 0.075
GOAL_WALL = 0.01
GOAL_HH = 0.0175
STRIKE_CLEARANCE = 0.003           # the blade's underside above the table during the stroke
STRIKE_GAP = 0.03                  # free space between the blade and the puck before the stroke
STOP_SHORT = 0.012                 # the blade's face stops this far short of the goal mouth
AIM_DEPTH = 0.03                   # the stroke aims at this point on the goal's axis behind the mouth


def stick_parts(s: float = 1.0) -> list[tuple]:
    sx, sy, sz = SHAFT_HALF
    bx, by, bz = BLADE_HALF
    return [("box", (sx, sy, sz), (0.0, 0.0, 0.0)),
            ("box", (bx, by, bz), (sx - bx, BLADE_Y, bz - sz))]


def goal_parts() -> list[tuple]:
    w, d, h, g = GOAL_WALL, GOAL_DEPTH, GOAL_HH, GOAL_IN_HALF
    return [("box", (d / 2, w / 2, h), (d / 2, g + w / 2, h)),
            ("box", (d / 2, w / 2, h), (d / 2, -g - w / 2, h)),
            ("box", (w / 2, g + w, h), (d + w / 2, 0.0, h))]


class Hockey(Task):
    name = "hockey"
    n_variations = len(SIDES)
    unsupported_factors: ClassVar[dict[str, str]] = {}

    def instructions(self, variation: int) -> list[str]:
        s = SIDES[variation]
        return [f"hit the puck into the {s} goal", f"use the hockey stick to shoot the puck into the {s} goal",
                f"pick up the stick and strike the puck into the goal on the {s}",
                f"score a goal in the {s} net with the puck",
                f"grab the hockey stick and hit the puck into the {s} hand goal"]

    # --- scene -------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        self.side = SIDES[variation]
        rs, ms = role_scale(world, "receiver"), role_scale(world, "manipulated")
        goal_half_y = (GOAL_IN_HALF + GOAL_WALL) * rs
        goal_half_x = (GOAL_DEPTH + GOAL_WALL) * rs / 2
        for _ in range(500):
            puck = np.array([rng.uniform(0.05, 0.1), rng.uniform(-0.05, 0.05)])
            goals, fps = [], []
            for sgn in (1.0, -1.0):
                mouth = np.array([rng.uniform(0.18, 0.22), sgn * rng.uniform(0.1, 0.14)])
                d = mouth - puck
                gyaw = float(np.arctan2(d[1], d[0]) + rng.uniform(-0.15, 0.15))
                a = np.array([np.cos(gyaw), np.sin(gyaw)])
                goals.append((mouth, gyaw))
                fps.append(footprint(mouth + a * goal_half_x, gyaw, goal_half_x, goal_half_y))
            if rects_overlap(fps[0], fps[1]) or not all(inside_table(f, (-0.16, -0.31), (0.33, 0.31)) for f in fps):
                continue
            sgn = 1.0 if rng.random() < 0.5 else -1.0
            stick = np.array([rng.uniform(-0.1, 0.0), sgn * rng.uniform(0.17, 0.23)])
            stick_yaw = float(rng.uniform(-0.3, 0.3))
            s_fp = self._stick_corners(stick, stick_yaw, ms)
            if not inside_table(s_fp, (-0.16, -0.29), (0.3, 0.29)):
                continue
            grown = hull(np.concatenate([s_fp + o for o in ((0.03, 0.03), (-0.03, 0.03), (0.03, -0.03),
                                                            (-0.03, -0.03))]))
            if rects_overlap(grown, footprint(puck, 0.0, PUCK_R * ms, PUCK_R * ms, 0.03)):
                continue
            if any(rects_overlap(grown, f) for f in fps):
                continue
            break
        else:
            raise RuntimeError("could not lay out the hockey scene")
        colors = [COLOR_NAMES[i] for i in rng.choice(len(COLOR_NAMES), 4, replace=False)]
        self.goals = {}
        for side, (mouth, gyaw), c in zip(SIDES, goals, colors[:2]):
            self.goals[side] = add_parts(world, f"goal_{side}", goal_parts(), (mouth[0], mouth[1], 0.0), COLORS[c],
                                         mass=0.0, yaw=gyaw, role="receiver", scale=rs,
                                         size=(GOAL_IN_HALF * rs, GOAL_DEPTH * rs))
        self.puck = world.add_cylinder("puck", PUCK_R, PUCK_HH, (*puck, PUCK_HH), COLORS[colors[2]], mass=0.03,
                                       role="manipulated", friction=PUCK_FRICTION)
        self.stick = add_parts(world, "stick", stick_parts(), (stick[0], stick[1], SHAFT_HALF[2] * ms),
                               COLORS[colors[3]], mass=0.08, yaw=stick_yaw, role="manipulated", friction=1.0,
                               scale=ms, size=tuple(h * ms for h in SHAFT_HALF))
        self.targets = [self.stick.name]        # holding the puck is a wrong-object choice
        # keep distractors off the stroke: the stick from behind the puck to the goal mouth, and the puck's path
        mouth, gyaw = goals[SIDES.index(self.side)]
        aim = mouth + np.array([np.cos(gyaw), np.sin(gyaw)]) * AIM_DEPTH * rs
        u = (aim - puck) / np.linalg.norm(aim - puck)
        theta = float(np.arctan2(u[1], u[0]))
        face = puck - u * (PUCK_R * ms + STRIKE_GAP)
        origin = face - rot2(theta) @ (np.array([SHAFT_HALF[0], BLADE_Y]) * ms)
        start = self._stick_corners(origin, theta, ms)
        reserve_sweep(world, "hockey_sweep", [hull(np.concatenate([start, start + (mouth - face)])),
                                              hull([puck + v for v in ((0.03, 0.03), (-0.03, 0.03), (0.03, -0.03),
                                                                       (-0.03, -0.03))] + [aim])])
        grip = stick + rot2(stick_yaw) @ (np.array([-SHAFT_HALF[0] + GRIP_FROM_END, 0.0]) * ms)
        reserve_grasp(world, "hockey_grasp", grip, stick_yaw)

    @staticmethod
    def _stick_corners(origin, yaw: float, s: float) -> np.ndarray:
        x0, x1 = -SHAFT_HALF[0] * s, SHAFT_HALF[0] * s
        y0, y1 = -SHAFT_HALF[1] * s, (BLADE_Y + BLADE_HALF[1]) * s
        local = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        return np.asarray(origin, float)[:2] + local @ rot2(yaw).T

    def _goal_frame(self, world, side: str):
        g = self.goals[side]
        p, q = world.pose(g.name)
        return p[:2], yaw_of(q)

    # --- expert ------------------------------------------------------------------------------------------
    def expert(self, world):
        s = self.stick.scale
        pos, yaw = handle_grasp(world, self.stick.name, (-SHAFT_HALF[0] + GRIP_FROM_END) * s, SHAFT_HALF[2] * s)
        yield self.act(pos, yaw, open_=False)
        yield self.act((pos[0], pos[1], LIFT_Z), yaw, open_=False)
        pp, _ = world.pose(self.puck.name)
        r = self.puck.size[0]
        mouth, gyaw = self._goal_frame(world, self.side)
        a = np.array([np.cos(gyaw), np.sin(gyaw)])
        aim = mouth + a * AIM_DEPTH * self.goals[self.side].scale
        u = (aim - pp[:2]) / np.linalg.norm(aim - pp[:2])
        theta = float(np.arctan2(u[1], u[0]))
        face = pp[:2] - u * (r + STRIKE_GAP)
        z = SHAFT_HALF[2] * s + STRIKE_CLEARANCE        # the shaft's and the blade's undersides are level
        start, act_yaw, _ = stick_pose_target(world, self.stick.name, (SHAFT_HALF[0] * s, BLADE_Y * s), face, z,
                                              [theta])
        yield self.act(start, act_yaw, open_=False)
        # stroke length: the blade's face stops STOP_SHORT before the mouth line (measured along the goal axis)
        t = float((mouth - face) @ a / max(u @ a, 0.3)) - STOP_SHORT / max(u @ a, 0.3)
        end = start.copy()
        end[:2] += u * t
        yield self.act(end, act_yaw, open_=False, ignore_collisions=True)
        up = end.copy()
        up[2] += 0.08
        yield self.act(up, act_yaw, open_=False)

    # --- success -----------------------------------------------------------------------------------------
    def in_goal(self, world, side: str) -> bool:
        p, _ = world.pose(self.puck.name)
        mouth, gyaw = self._goal_frame(world, side)
        local = rot2(-gyaw) @ (p[:2] - mouth)
        half, depth = self.goals[side].size
        r = self.puck.size[0]
        # in by its radius, or as far as a small goal lets a large puck go (RO-SIZE / MO-SIZE)
        return bool(min(r, depth - r - 0.004) <= local[0] <= depth and abs(local[1]) < half
                    and p[2] < self.puck.size[1] + 0.01)

    def success(self, world):
        return self.in_goal(world, self.side)

    def debug(self, world) -> str:
        p, _ = world.pose(self.puck.name)
        mouth, gyaw = self._goal_frame(world, self.side)
        local = rot2(-gyaw) @ (p[:2] - mouth)
        return f"puck in goal frame x={local[0]:+.3f} y={local[1]:+.3f} z={p[2]:.3f}"
