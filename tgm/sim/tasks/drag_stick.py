"""drag_stick: grasp the stick and use it to drag the cube onto the target square of the named colour.

Three flat coloured squares lie in a row near the robot (visual only, so the cube slides over them), a cube
lies further out and a long stick lies at the side of the table (RLBench's drag_stick: the cube is out of easy
reach, the stick pulls it in). The expert grasps the stick by its handle end (fingers across it), lifts it,
lowers it onto the table beyond the cube with its long side across the line from the cube to the named target
(the cube meets the stick's middle, so the hand passes about 9 cm beside the cube), drags it straight towards
the target (``ignore_collisions``) with the stick's underside a few millimetres above the table until the
cube's centre lies on the target, and lifts the stick away: five keyframes. The drag is planned from the grasp
as it was measured after closing (tgm.sim.tasks._bodies.held_offset), so a stick that slipped a little
in the fingers is still placed right. Success (RLBench's condition): the cube's centre inside the named square,
the cube upright on the table.

Variations: the 20 colours of the named target. Roles: the stick and the cube are ``manipulated`` (MO-*), the
target squares the ``receiver`` (RO-SIZE scales them; RO-COLOR is unsupported, the instruction names them by
colour). The area the stick and the cube sweep, and the hand's footprint at the grasp, are kept free of COLOSSEUM's
distractors.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import role_scale
from tgm.sim.tasks._shapes import add_colour_pads, rot2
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
    upright,
)
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

STICK_HALF = (0.11, 0.008, 0.01)     # long axis along the stick's x
GRIP_FROM_END = 0.025                # grasp point from the handle end (the stick's -x end)
CONTACT_X = 0.015                    # the cube meets the stick this far past its centre (away from the hand)
CUBE_HALF = 0.02
TARGET_HALF = 0.05
TARGET_THICK = 0.001
N_TARGETS = 3
DRAG_CLEARANCE = 0.004               # the stick's underside above the table while dragging
BEHIND_GAP = 0.03                    # free space between the lowered stick and the cube
SLIDE_ALLOWANCE = 0.025              # the cube slides on by about this much when the stick stops (measured)


class DragStick(Task):
    name = "drag_stick"
    n_variations = len(COLOR_NAMES)
    unsupported_factors: ClassVar[dict[str, str]] = {
        "ro_color": "the receivers are the target squares, which the instruction names by colour: "
                    "recolouring them would change the task",
    }

    def instructions(self, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [f"use the stick to drag the cube onto the {c} target",
                f"grab the stick and pull the cube onto the {c} square with it",
                f"pick up the stick and use it to drag the block to the {c} target",
                f"drag the cube to the {c} target using the stick",
                f"with the stick, pull the cube onto the {c} coloured square"]

    # --- scene -------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        color = COLOR_NAMES[variation]
        others = [c for c in COLOR_NAMES if c != color]
        colors = [color, *[others[i] for i in rng.choice(len(others), N_TARGETS - 1, replace=False)]]
        rs, ms = role_scale(world, "receiver"), role_scale(world, "manipulated")
        half = TARGET_HALF * rs
        sh = tuple(h * ms for h in STICK_HALF)
        ch = CUBE_HALF * ms
        placed = False
        for _ in range(300):
            # targets in a row near the robot, the cube further out, the stick along the side
            ys = np.sort(rng.uniform(-0.27 + half, 0.27 - half, N_TARGETS))
            if np.min(np.diff(ys)) < 2 * half + 0.015:
                continue
            spots = [np.array([rng.uniform(-0.11 + half * 0.5, -0.02), y]) for y in ys]
            cube = np.array([rng.uniform(0.1, 0.17), rng.uniform(-0.1, 0.1)])
            c_fp = footprint(cube, 0.0, ch * 1.5, ch * 1.5, 0.03)
            for _ in range(100):
                side = 1.0 if rng.random() < 0.5 else -1.0
                stick = np.array([rng.uniform(0.03, 0.18), side * rng.uniform(0.17, 0.25)])
                stick_yaw = float(rng.uniform(-0.35, 0.35))
                s_fp = footprint(stick, stick_yaw, sh[0], sh[1], 0.03)
                if not inside_table(footprint(stick, stick_yaw, sh[0], sh[1]), (-0.16, -0.29), (0.3, 0.29)):
                    continue
                if rects_overlap(s_fp, c_fp) or any(rects_overlap(s_fp, footprint(s, 0.0, half, half))
                                                    for s in spots):
                    continue
                placed = True
                break
            if placed:
                break
        if not placed:
            raise RuntimeError("could not lay out the drag_stick scene")
        order = rng.permutation(N_TARGETS)          # which spot gets which colour
        self.target_half = half
        self.target_names = add_colour_pads(world, [colors[i] for i in order], spots, half, TARGET_THICK)
        self.target = f"target_{color}"
        goal = np.asarray(spots[int(np.where(order == 0)[0][0])])
        d = goal - cube
        u = d / np.linalg.norm(d)
        cube_yaw = float(np.arctan2(u[1], u[0]))       # a face towards the target: the stick meets it flat
        free = [c for c in COLOR_NAMES if c not in colors]
        cube_color, stick_color = (free[i] for i in rng.choice(len(free), 2, replace=False))
        self.cube = world.add_box("cube", (CUBE_HALF,) * 3, (*cube, CUBE_HALF), COLORS[cube_color], mass=0.05,
                                  orientation=pb.getQuaternionFromEuler([0, 0, cube_yaw]), role="manipulated",
                                  friction=0.5)
        self.stick = world.add_box("stick", STICK_HALF, (*stick, STICK_HALF[2]), COLORS[stick_color], mass=0.08,
                                   orientation=pb.getQuaternionFromEuler([0, 0, stick_yaw]), role="manipulated",
                                   friction=1.0)
        self.targets = [self.stick.name]        # holding the cube itself is a wrong-object choice
        # keep distractors off the stick's drag sweep (either hand side) and the cube's path
        n = np.array([-u[1], u[0]])
        back = cube - u * (ch + sh[1] + BEHIND_GAP)
        ends = [back + n * (sh[0] + 0.02), back - n * (sh[0] + 0.02)]
        fwd = goal - cube
        reserve_sweep(world, "drag_sweep", [hull([*ends, *(e + fwd for e in ends)])])
        grip = stick + rot2(stick_yaw) @ np.array([-sh[0] + GRIP_FROM_END * ms, 0.0])
        reserve_grasp(world, "drag_grasp", grip, stick_yaw)

    # --- expert ------------------------------------------------------------------------------------------
    def expert(self, world):
        sh = self.stick.size
        pos, yaw = handle_grasp(world, self.stick.name, -sh[0] + GRIP_FROM_END * self.stick.scale, sh[2])
        yield self.act(pos, yaw, open_=False)
        yield self.act((pos[0], pos[1], LIFT_Z), yaw, open_=False)
        cp, cq = world.pose(self.cube.name)
        goal, _ = world.pose(self.target)
        d = goal[:2] - cp[:2]
        dist = float(np.linalg.norm(d))
        u = d / max(dist, 1e-6)
        # the cube's extent along the drag direction (it may have turned a little)
        ch = self.cube.size[0]
        rel = float(yaw_of(cq) - np.arctan2(u[1], u[0]))
        reach = ch * (abs(np.cos(rel)) + abs(np.sin(rel)))
        contact = cp[:2] - u * (reach + sh[1] + BEHIND_GAP)
        heading = float(np.arctan2(u[1], u[0]))
        z = sh[2] + DRAG_CLEARANCE
        start, act_yaw, _ = stick_pose_target(
            world, self.stick.name, (CONTACT_X * self.stick.scale, 0.0), contact, z,
            [heading + np.pi / 2, heading - np.pi / 2])
        yield self.act(start, act_yaw, open_=False)
        travel = dist - SLIDE_ALLOWANCE + BEHIND_GAP
        end = start.copy()
        end[:2] += u * travel
        yield self.act(end, act_yaw, open_=False, ignore_collisions=True)
        back = end.copy()
        back[:2] -= u * 0.01
        back[2] += 0.08
        yield self.act(back, act_yaw, open_=False)

    # --- success -----------------------------------------------------------------------------------------
    def success(self, world):
        p, q = world.pose(self.cube.name)
        g, _ = world.pose(self.target)
        local = rot2(0.0) @ (p[:2] - g[:2])
        inside = max(abs(local[0]), abs(local[1])) < self.target_half
        return bool(inside and upright(q) and p[2] < self.cube.size[2] + 0.01)
