"""slide_block_to_color_target: push a block (gripper closed) onto the target square of the named colour.

Four flat coloured squares lie on the table (visual only, so the block slides over them) and one block. The
expert closes the gripper behind the block, pushes it in a straight line (ignore_collisions=True) until its
centre lies on the named target, and lifts the hand away: three keyframes. The block is placed with a face
towards its target so the push acts through its centre. Success: the block's centre inside the named square
and the block upright on the table.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._shapes import add_colour_pads
from tgm.sim.tasks.base import Task

BLOCK_HALF = 0.02
TARGET_HALF = 0.05           # half side of a target square
TARGET_THICK = 0.001         # half thickness; the squares are visual only (no collision)
N_TARGETS = 4
PUSH_Z = 0.02                # grasp-frame height while pushing (fingertips ~1.1 cm below it)
FINGER_HALF = 0.015          # half extent of the closed fingers along the push direction
PRE_PUSH_GAP = 0.035         # free space between the fingers and the block before the push
SLIDE_ALLOWANCE = 0.02      # the block slides on by about this much after the fingers stop


class SlideBlockToColorTarget(Task):
    name = "slide_block_to_color_target"
    n_variations = len(COLOR_NAMES)
    unsupported_factors = {
        "ro_color": "the receivers are the target squares, which the instruction names by colour: "
                    "recolouring them would change the task",
    }

    def instructions(self, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [f"slide the block to the {c} target", f"push the block onto the {c} square",
                f"slide the cube onto the {c} target area", f"move the block until it sits on the {c} target",
                f"push the block to the {c} coloured square"]

    def build(self, world, rng, variation):
        color = COLOR_NAMES[variation]
        others = [c for c in COLOR_NAMES if c != color]
        picked = [others[i] for i in rng.choice(len(others), N_TARGETS - 1, replace=False)]
        colors = [color, *picked]
        order = rng.permutation(N_TARGETS)
        s_r = world.perturbation.scale_for("receiver") if world.perturbation is not None else 1.0
        half = TARGET_HALF * s_r
        spots, block_spot, goal_k = None, None, int(np.where(order == 0)[0][0])
        for _ in range(50):
            spots = self.sample_positions(rng, N_TARGETS, 2 * half * 1.42 + 0.01,
                                          x_range=(-0.12 + half, 0.28 - half),
                                          y_range=(-0.28 + half, 0.28 - half))
            for _ in range(200):
                b = np.array([rng.uniform(-0.06, 0.2), rng.uniform(-0.2, 0.2)])
                dists = [np.linalg.norm(b - s) for s in spots]
                if min(dists) > half + 0.03 and dists[goal_k] > half * 1.42 + 0.06:
                    block_spot = b
                    break
            if block_spot is not None:
                break
        if block_spot is None:
            raise RuntimeError("could not place the block")
        self.target_half = half
        self.target_names = add_colour_pads(world, [colors[i] for i in order], spots, half, TARGET_THICK)
        self.target = f"target_{color}"
        goal = np.asarray(spots[goal_k])
        d = goal - block_spot
        yaw = float(np.arctan2(d[1], d[0]))
        block_color = [c for c in COLOR_NAMES if c not in colors][rng.integers(len(COLOR_NAMES) - N_TARGETS)]
        self.block = world.add_box("block", (BLOCK_HALF,) * 3, (*block_spot, BLOCK_HALF), COLORS[block_color],
                                   mass=0.05, orientation=pb.getQuaternionFromEuler([0, 0, yaw]),
                                   role="manipulated", friction=0.5)

    def expert(self, world):
        half = self.block.size[0]
        bpos, _ = world.pose(self.block.name)
        goal, _ = world.pose(self.target)
        d = goal[:2] - bpos[:2]
        dist = float(np.linalg.norm(d))
        u = d / max(dist, 1e-6)
        # closing axis (world y at yaw 0) perpendicular to the push: the fingers push side by side
        yaw = float(np.arctan2(u[1], u[0]))
        yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
        z = max(PUSH_Z, 0.011 + 0.004)
        back = half + FINGER_HALF + PRE_PUSH_GAP
        start = bpos[:2] - u * back
        end = goal[:2] - u * (half + FINGER_HALF + SLIDE_ALLOWANCE)
        yield self.act((*start, z), yaw, open_=False)
        yield self.act((*end, z), yaw, open_=False, ignore_collisions=True)
        yield self.act((*end, z + 0.1), yaw, open_=False)

    def success(self, world):
        p, q = world.pose(self.block.name)
        g, _ = world.pose(self.target)
        inside = max(abs(p[0] - g[0]), abs(p[1] - g[1])) < self.target_half
        up = np.array(pb.getMatrixFromQuaternion(list(q))).reshape(3, 3)[2, 2] > 0.95
        return bool(inside and up and p[2] < self.block.size[2] + 0.01)
