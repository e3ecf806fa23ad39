"""open_drawer: open the named drawer (bottom / middle / top) of a chest of three drawers.

The chest is articulated (one prismatic joint per drawer) and stepped: each lower drawer protrudes further,
so the top-down grasp of a drawer's fin handle has free space above it (see ``_articulated_util``). The
expert grasps the fin, pulls straight along the drawer axis (ignore_collisions) and lets go.
Success (RLBench's condition): the named drawer's joint is more than ``OPEN_THRESHOLD`` open.
"""

from __future__ import annotations

import numpy as np

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks import _articulated_util as au
from tgm.sim.tasks.base import Task

OPEN_THRESHOLD = 0.10
PULL = 0.14


def sample_cabinet_pose(rng, scale: float = 1.0):
    """Back-wall position and yaw; a bigger cabinet moves back so its pulled-out bottom drawer stays reachable."""
    x = float(rng.uniform(0.30, 0.34)) + au.section_depth(0) * (scale - 1.0)
    return (x, float(rng.uniform(-0.12, 0.12))), float(rng.uniform(-0.3, 0.3))


def pull_actions(task, world, body, scale, drawer, pull=PULL, retreat=0.03):
    """Grasp drawer ``drawer``'s fin, pull it ``pull`` metres, release; then lift clear (``retreat`` metres
    further along the opening direction)."""
    yaw = au.body_yaw(world, body)
    axis = np.array([-np.cos(yaw), -np.sin(yaw), 0.0])          # the drawer's opening direction
    grasp = au.cabinet_fin_grasp(world, body, scale, drawer)
    yield task.act(grasp, yaw, open_=False)
    end = grasp + axis * pull
    yield task.act(end, yaw, open_=True, ignore_collisions=True)
    yield task.act(end + axis * retreat + np.array([0, 0, 0.1]), yaw, open_=True)


class OpenDrawer(Task):
    name = "open_drawer"
    n_variations = 3
    unsupported_factors = {
        "ro_color": "open_drawer has no receiver object (only the cabinet, which is the manipulated object)",
        "ro_texture": "open_drawer has no receiver object",
        "ro_size": "open_drawer has no receiver object",
    }

    def instructions(self, variation: int) -> list[str]:
        d = au.DRAWER_NAMES[variation]
        return [f"open the {d} drawer", f"grip the {d} handle and pull the {d} drawer open",
                f"slide the {d} drawer open", f"pull the {d} drawer out of the cabinet"]

    def build(self, world, rng, variation):
        self.drawer = int(variation)
        (x, y), yaw = sample_cabinet_pose(rng, world._role_scale("manipulated"))
        color = COLORS[COLOR_NAMES[rng.integers(len(COLOR_NAMES))]]
        self.cabinet, self.art = au.build_cabinet(world, "cabinet", (x, y, 0.0), yaw, color, role="manipulated")

    def expert(self, world):
        yield from pull_actions(self, world, self.cabinet.body, self.art.scale, self.drawer)

    def success(self, world):
        return (au.joint_position(world, self.cabinet.body, self.drawer) > OPEN_THRESHOLD
                and not world.grasped_objects())
