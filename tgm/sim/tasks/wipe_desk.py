"""wipe_desk: pick up the sponge and wipe the dirt off a strip of the desk in a zig-zag.

Dirt particles (small flat boxes, 5-8 of them: the variation) are scattered over a strip of the table whose
position and direction are random; a sponge (a box) lies elsewhere. As in RLBench's wipe_desk, a particle is
removed when the sponge wipes over it: a step hook checks, after every physics step, whether a particle lies
under the sponge's footprint while the sponge's underside is within a few millimetres of the table, and then
moves the particle out of the scene (below the floor; the body stays registered). The particles have no
collision shape, so the sponge glides over them instead of catching on millimetre steps.

The expert grasps the sponge across its short side, turns it so that its long side lies across the strip,
lowers it onto the near end of the strip (a lifted approach) and then wipes along a zig-zag whose vertices
alternate between the two sides of the strip (straight Cartesian moves with ``ignore_collisions``, the sponge
held a few millimetres above the table): the path whose curvature peaks the paper's remedy targets. The
zig-zag is computed from the strip the dirt lies on (visible), not from hidden state. Should a particle be
left (rare), the expert wipes straight over it once more. Success (RLBench's condition): all dirt removed.

Roles: the sponge is ``manipulated``, the dirt is the ``receiver`` (RO-SIZE scales the particles; the
removal test reads their sizes back). Under MO-SIZE the sponge's size is read back from ``Obj.size``.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS, DARK_COLORS
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

COUNTS = (5, 6, 7, 8)
SPONGE_HALF = (0.045, 0.025, 0.015)     # long side across the strip while wiping; grasped across y
DIRT_HALF = (0.008, 0.008, 0.001)
STRIP_LEN = 0.2
STRIP_HALF_W = 0.03                     # dirt centres lie within +-3 cm of the strip's centre line
ZIGZAG_VERTICES = 5
ZIGZAG_AMPLITUDE = 0.02
WIPE_CLEARANCE = 0.003                  # the sponge's underside above the table while wiping
CONTACT_Z = 0.009                       # a particle is wiped when the underside is below this height
HIDDEN = (0.0, 0.0, -2.0)               # wiped particles go below the floor


class WipeDesk(Task):
    name = "wipe_desk"
    n_variations = len(COUNTS)
    unsupported_factors: dict[str, str] = {}

    def instructions(self, variation: int) -> list[str]:
        n = COUNTS[variation]
        return ["wipe dirt off the desk", f"use the sponge to clean the {n} spots of dirt off the table",
                "pick up the sponge and wipe the desk clean", f"wipe away the {n} dirt particles with the sponge",
                "clean the dirty strip of the desk with the sponge"]

    # --- scene -------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        n = COUNTS[variation]
        # the strip runs roughly left-right in front of the robot, tilted by up to 20 degrees
        self.center = np.array([rng.uniform(0.02, 0.14), rng.uniform(-0.06, 0.06)])
        self.angle = float(np.pi / 2 + rng.uniform(-0.35, 0.35))
        self.axis = np.array([np.cos(self.angle), np.sin(self.angle)])
        self.normal = np.array([-self.axis[1], self.axis[0]])
        dirt_color = DARK_COLORS[rng.integers(len(DARK_COLORS))]
        sponge_choices = [c for c in COLOR_NAMES if c != dirt_color]
        sponge_color = sponge_choices[rng.integers(len(sponge_choices))]
        # dirt: stratified along the strip so it covers the whole length, random across
        self.dirt = []
        edges = np.linspace(-STRIP_LEN / 2, STRIP_LEN / 2, n + 1)
        for k in range(n):
            u = rng.uniform(edges[k] + 0.004, edges[k + 1] - 0.004)
            v = rng.uniform(-STRIP_HALF_W, STRIP_HALF_W)
            xy = self.center + u * self.axis + v * self.normal
            q = pb.getQuaternionFromEuler([0, 0, rng.uniform(0, np.pi / 2)])
            obj = world.add_box(f"dirt_{k}", DIRT_HALF, (*xy, DIRT_HALF[2]), COLORS[dirt_color], mass=0.0,
                                orientation=q, role="receiver")
            pb.setCollisionFilterGroupMask(obj.body, -1, 0, 0, physicsClientId=world.c)
            self.dirt.append(obj.name)
        # the sponge: off the strip (at least 9 cm from its rectangle)
        for _ in range(1000):
            p = np.array([rng.uniform(-0.05, 0.25), rng.uniform(-0.26, 0.26)])
            d = p - self.center
            u, v = abs(d @ self.axis), abs(d @ self.normal)
            gap = np.hypot(max(u - STRIP_LEN / 2, 0.0), max(v - STRIP_HALF_W, 0.0))
            if gap > 0.09:
                break
        else:
            raise RuntimeError("could not place the sponge")
        yaw = rng.uniform(-np.pi / 3, np.pi / 3)
        self.sponge = world.add_box("sponge", SPONGE_HALF, (*p, SPONGE_HALF[2]), COLORS[sponge_color],
                                    mass=0.05, orientation=pb.getQuaternionFromEuler([0, 0, yaw]),
                                    role="manipulated", friction=1.2)
        self.wiped: set[str] = set()
        world.step_hooks.append(self._wipe_hook)

    def _wipe_hook(self, world) -> None:
        if len(self.wiped) == len(self.dirt):
            return
        lo, _ = pb.getAABB(self.sponge.body, -1, physicsClientId=world.c)
        if lo[2] > CONTACT_Z:
            return
        p, q = world.pose(self.sponge.body)
        rot = np.array(pb.getMatrixFromQuaternion(list(q))).reshape(3, 3)
        hx, hy, _ = self.sponge.size
        for name in self.dirt:
            if name in self.wiped:
                continue
            obj = world.objects[name]
            dp, _ = world.pose(obj.body)
            local = rot.T @ (dp - p)
            r = obj.size[0]
            if abs(local[0]) <= hx + r and abs(local[1]) <= hy + r:
                self.wiped.add(name)
                pb.resetBasePositionAndOrientation(obj.body, HIDDEN, (0, 0, 0, 1), physicsClientId=world.c)

    # --- expert ------------------------------------------------------------------------------------------
    def expert(self, world):
        pos, quat = world.pose(self.sponge.name)
        sponge_yaw = yaw_of(quat)
        grasp_yaw = float(_wrap_half(sponge_yaw))            # fingers close across the sponge's short side
        grasp_z = max(pos[2], 0.014)
        yield self.act((pos[0], pos[1], grasp_z), grasp_yaw, open_=False)
        # the sponge's underside sits (grasp frame z - underside z) below the grasp frame
        g, _ = world.robot.grasp_pose()
        lo, _ = pb.getAABB(self.sponge.body, -1, physicsClientId=world.c)
        _, quat = world.pose(self.sponge.name)
        delta = yaw_of(quat) - grasp_yaw  # sponge yaw relative to the gripper
        z = (g[2] - lo[2]) + WIPE_CLEARANCE
        # the strip, as the dirt shows it: its centre line and ends
        wipe_yaw = float(_wrap_half(self.angle + np.pi / 2 - delta))   # long side across the strip
        hx = self.sponge.size[1]                              # the sponge's half extent along the strip
        u0, u1 = -STRIP_LEN / 2 - 0.5 * hx, STRIP_LEN / 2 + 0.5 * hx
        for i in range(ZIGZAG_VERTICES):
            t = i / (ZIGZAG_VERTICES - 1)
            u = u0 + (u1 - u0) * t
            v = ZIGZAG_AMPLITUDE * (1 if i % 2 == 0 else -1)
            xy = self.center + u * self.axis + v * self.normal
            # first vertex: lifted approach onto the strip; then straight strokes with the sponge held low
            yield self.act((xy[0], xy[1], z), wipe_yaw, open_=False, ignore_collisions=i > 0)
        for _ in range(2):   # a particle left behind: one more straight stroke over it
            left = [n for n in self.dirt if n not in self.wiped]
            if not left:
                break
            dp, _ = world.pose(left[0])
            yield self.act((dp[0], dp[1], z), wipe_yaw, open_=False, ignore_collisions=True)
        g, _ = world.robot.grasp_pose()
        yield self.act((g[0], g[1], g[2] + 0.1), wipe_yaw, open_=False)

    # --- success -----------------------------------------------------------------------------------------
    def success(self, world):
        return len(self.wiped) == len(self.dirt)


def _wrap_half(a: float) -> float:
    """Wrap an angle into [-pi/2, pi/2): a gripper yaw is the same grasp modulo pi."""
    return (a + np.pi / 2) % np.pi - np.pi / 2
