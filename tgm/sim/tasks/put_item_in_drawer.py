"""put_item_in_drawer: open the named drawer of the chest and put the block from the cabinet top into it.

As in RLBench, the item lies on top of the cabinet. The expert pulls the named drawer open by its fin handle
(as in open_drawer), picks the block from the cabinet top and drops it into the exposed part of the open
drawer (the stepped chest leaves free space above it). Success: the block lies inside the named drawer's
volume and nothing is grasped.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks import _articulated_util as au
from tgm.sim.tasks.base import Task
from tgm.sim.tasks.open_drawer import pull_actions, sample_cabinet_pose

ITEM_HALF = 0.018
PULL = 0.15


class PutItemInDrawer(Task):
    name = "put_item_in_drawer"
    n_variations = 3

    def instructions(self, variation: int) -> list[str]:
        d = au.DRAWER_NAMES[variation]
        return [f"put the item in the {d} drawer", f"put the block away in the {d} drawer",
                f"open the {d} drawer and place the block inside of it",
                f"leave the block in the {d} drawer"]

    def build(self, world, rng, variation):
        self.drawer = int(variation)
        (x, y), yaw = sample_cabinet_pose(rng, world._role_scale("receiver"))
        names = list(COLOR_NAMES)
        c_cab = names.pop(int(rng.integers(len(names))))
        c_item = names[int(rng.integers(len(names)))]
        self.cabinet, self.art = au.build_cabinet(world, "cabinet", (x, y, 0.0), yaw, COLORS[c_cab],
                                                  role="receiver")
        s = self.art.scale
        top_z = (au.PLINTH + 3 * au.CAB_H + au.WALL / 2) * s
        lx = -au.CAB_D / 2 * s + rng.uniform(-0.02, 0.02)
        # A bigger cabinet stands further back (sample_cabinet_pose keeps its pulled-out bottom drawer in
        # reach) and taller, so the middle of its top can lie beyond the arm's reach for a top-down grasp
        # (x ~ 0.30 m at 0.30 m height). Past scale 1, move the item forward by what the back moved (less the
        # larger half-depth) plus 4 cm per unit of scale for the lost reach at the greater height; always keep
        # the item's footprint (any yaw it gets) on the top, off its front edge and back wall.
        lx -= (au.section_depth(0) - au.CAB_D / 2 + 0.04) * max(s - 1.0, 0.0)
        foot = ITEM_HALF * world._role_scale("manipulated") * (np.cos(0.5) + np.sin(0.5)) + 0.006
        lx = float(np.clip(lx, -au.CAB_D * s + foot, -au.WALL * s - foot))
        local = np.array([lx, rng.uniform(-0.04, 0.04), top_z])
        p = au.to_world(world, self.cabinet.body, local)
        iyaw = yaw + float(rng.uniform(-0.5, 0.5))
        self.item = world.add_box("item", (ITEM_HALF,) * 3, (p[0], p[1], top_z + ITEM_HALF), COLORS[c_item],
                                  mass=0.05, orientation=pb.getQuaternionFromEuler([0, 0, iyaw]),
                                  role="manipulated")

    def expert(self, world):
        body, s = self.cabinet.body, self.art.scale
        # lift straight off the fin: the bottom drawer pulled out of a near cabinet ends ~0.28 m from the robot's
        # base, and another 3 cm towards it (open_drawer's retreat) is out of the arm's reach 10 cm up
        yield from pull_actions(self, world, body, s, self.drawer, pull=PULL, retreat=0.0)
        pos, quat = world.pose("item")
        yield self.act(pos, self.grasp_yaw(quat), open_=False)
        # drop point: the middle of the drawer's exposed interior, a little above its floor
        g = au.drawer_geometry(self.drawer)
        q = au.joint_position(world, body, self.drawer)
        half = self.item.size[0]
        exposed = q - 0.035 if self.drawer == 2 else q + au.STEP * s - au.FIN[0] * s - 0.03
        x_local = max(0.03, exposed / 2 + 0.0)
        st = pb.getLinkState(body, self.drawer, computeForwardKinematics=True, physicsClientId=world.c)
        floor = (-g["hd"] / 2 + au.WALL) * s
        local = [x_local, 0.0, floor + half + 0.012]
        drop = np.array(pb.multiplyTransforms(st[4], st[5], local, [0, 0, 0, 1])[0])
        yaw = au.body_yaw(world, body)
        yield self.act(drop, yaw, open_=True)
        yield self.act(drop + np.array([0, 0, 0.12]), yaw, open_=True)

    def success(self, world):
        p = world.pose("item")[0]
        return (au.point_in_drawer(world, self.cabinet.body, self.art.scale, self.drawer, p)
                and not world.grasped_objects())
