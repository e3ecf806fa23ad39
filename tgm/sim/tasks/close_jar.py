"""close_jar: put the lid on the jar of the named colour (a second jar of another colour is the distractor).

The jars are hollow: an octagonal wall of 8 boxes on a disc (low-poly). The lid is a flat disc with a knob on
top (the knob is what the gripper holds, so a lid wider than the gripper's opening can still be picked up).
Screwing is not modelled: success is the lid resting on the target jar's rim, centred within a tolerance, level,
and released.
"""

from __future__ import annotations

import numpy as np

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import (
    add_parts,
    gripper_target,
    held_offset,
    role_scale,
)
from tgm.sim.tasks._shapes import tilt
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

JAR_R = 0.03            # outer radius
JAR_WALL = 0.008
JAR_HH = 0.035          # half height (the jar is 7 cm tall)
JAR_FLOOR_HH = 0.003
LID_R = 0.04
LID_HH = 0.006
KNOB_HALF = (0.01, 0.01, 0.014)
GRASP_ABOVE_DISC = 0.013   # the fingertips reach 11 mm below the grasp point: keep them off the disc
XY_TOL = 0.012
N_SIDES = 8


def jar_parts() -> list[tuple]:
    """Octagonal wall (8 boxes) on a floor disc; origin at the jar's centre (half height above the table)."""
    rm = JAR_R - JAR_WALL / 2
    half_len = JAR_R * np.tan(np.pi / N_SIDES) + 0.001
    parts = [("cyl", (JAR_R, JAR_FLOOR_HH), (0.0, 0.0, -JAR_HH + JAR_FLOOR_HH))]
    for k in range(N_SIDES):
        a = 2 * np.pi * k / N_SIDES
        parts.append(("box", (JAR_WALL / 2, half_len, JAR_HH), (rm * np.cos(a), rm * np.sin(a), 0.0), a))
    return parts


class CloseJar(Task):
    name = "close_jar"
    n_variations = len(COLOR_NAMES)

    def instructions(self, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [f"close the {c} jar", f"screw on the {c} jar lid", f"put the lid on the {c} jar",
                f"grasping the lid, lift it from the table and use it to seal the {c} jar",
                f"pick up the lid and place it on top of the {c} jar"]

    def build(self, world, rng, variation):
        color = COLOR_NAMES[variation]
        others = [c for c in COLOR_NAMES if c != color]
        other = others[int(rng.integers(len(others)))]
        lid_choices = [c for c in others if c != other]
        lid_color = lid_choices[int(rng.integers(len(lid_choices)))]
        spots = self.sample_positions(rng, 3, 0.13, x_range=(-0.08, 0.24), y_range=(-0.22, 0.22))
        rs = role_scale(world, "receiver")
        self.jars = {}
        for key, c, p in (("target", color, spots[0]), ("distractor", other, spots[1])):
            obj = add_parts(world, f"jar_{key}", jar_parts(), (p[0], p[1], JAR_HH * rs), COLORS[c], mass=0.5,
                            yaw=rng.uniform(-np.pi, np.pi), role="receiver", scale=rs,
                            size=(JAR_R * rs, JAR_HH * rs), semantic_color=key == "target")
            self.jars[key] = obj
        ms = role_scale(world, "manipulated")
        knob = ("box", KNOB_HALF, (0.0, 0.0, LID_HH + KNOB_HALF[2]))
        self.lid = add_parts(world, "lid", [("cyl", (LID_R, LID_HH), (0, 0, 0)), knob],
                             (spots[2][0], spots[2][1], LID_HH * ms), COLORS[lid_color], mass=0.05,
                             yaw=rng.uniform(-np.pi, np.pi), role="manipulated", scale=ms,
                             size=(LID_R * ms, LID_HH * ms))

    def expert(self, world):
        lid_hh = self.lid.size[1]
        p, q = world.pose(self.lid.name)
        yaw = self.grasp_yaw(q)
        yield self.act((p[0], p[1], p[2] + lid_hh + GRASP_ABOVE_DISC), yaw, open_=False)
        jar = self.jars["target"]
        jp, _ = world.pose(jar.name)
        top = jp[2] + jar.size[1]
        off = held_offset(world, self.lid.name)
        lid_yaw = yaw_of(world.pose(self.lid.name)[1])
        target, act_yaw = gripper_target(off, jp[:2], top + lid_hh + 0.004, [lid_yaw])
        yield self.act(target, act_yaw, open_=True)
        yield self.act((target[0], target[1], target[2] + 0.08), act_yaw, open_=True)

    def success(self, world):
        jar = self.jars["target"]
        jp, jq = world.pose(jar.name)
        lp, lq = world.pose(self.lid.name)
        top = jp[2] + jar.size[1]
        centred = np.linalg.norm(lp[:2] - jp[:2]) < XY_TOL * max(jar.scale, 1.0)
        on_rim = -0.004 < lp[2] - self.lid.size[1] - top < 0.01
        level = tilt(lq) < 0.15 and tilt(jq) < 0.15
        return bool(centred and on_rim and level and not world.grasped_objects())
