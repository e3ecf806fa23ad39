"""meat_off_grill: take the named piece of meat (chicken or steak) off the grill and put it on the plate.

The grill is a static box with a grate of thin bars on top; the two pieces of meat are flattened boxes of
different size and colour lying on the grate; the plate (the side area) stands on the table beside the grill.
Success (RLBench's condition): the named meat rests on the plate and nothing is grasped.
"""

from __future__ import annotations

import numpy as np

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import (
    add_parts,
    fold_gripper_yaw,
    gripper_target,
    held_offset,
    reserve_footprint,
    role_scale,
)
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

GRILL_HALF = (0.075, 0.1, 0.03)      # the grill's body (a box standing on the table)
BAR_HALF = 0.003
N_BARS = 7
GRILL_BODY_COLOR = (0.12, 0.12, 0.13)
BAR_COLOR = (0.6, 0.6, 0.62)
MEATS = {  # half extents (long axis along the meat's x), colour
    "chicken": ((0.03, 0.02, 0.015), (0.93, 0.78, 0.52)),
    "steak": ((0.036, 0.024, 0.012), (0.5, 0.12, 0.09)),
}
MEAT_NAMES = list(MEATS)
PLATE_R = 0.055
PLATE_HH = 0.004
GRASP_BELOW_TOP = 0.004    # fingertips reach 11 mm below the grasp point: stay clear of the grate


def grill_parts() -> tuple[list[tuple], list]:
    gx, gy, gh = GRILL_HALF
    parts = [("box", (gx, gy, gh), (0.0, 0.0, gh))]
    colors = [GRILL_BODY_COLOR]
    for k in range(N_BARS):
        x = -gx + 0.008 + (2 * gx - 0.016) * k / (N_BARS - 1)
        parts.append(("box", (BAR_HALF, gy - 0.004, BAR_HALF), (x, 0.0, 2 * gh + BAR_HALF)))
        colors.append(BAR_COLOR)
    for y in (-gy + 0.004, gy - 0.004):   # the grate's frame
        parts.append(("box", (gx, 0.004, BAR_HALF), (0.0, y, 2 * gh + BAR_HALF)))
        colors.append(BAR_COLOR)
    return parts, colors


class MeatOffGrill(Task):
    name = "meat_off_grill"
    n_variations = len(MEAT_NAMES)

    def instructions(self, variation: int) -> list[str]:
        m = MEAT_NAMES[variation]
        return [f"take the {m} off the grill", f"pick the {m} up from the grill and set it down on the plate",
                f"remove the {m} from the grill and put it on the plate",
                f"grasp the {m} and move it off the grill onto the plate",
                f"lift the {m} off the grill and place it on the side plate"]

    def build(self, world, rng, variation):
        self.target = MEAT_NAMES[variation]
        self.targets = [self.target]     # holding the other meat is a wrong-object choice (the evaluator's cause)
        rs = role_scale(world, "receiver")
        ms = role_scale(world, "manipulated")
        for _ in range(200):   # grill and plate far enough apart (resample both when the grill sits central)
            try:
                gp, pp = self.sample_positions(rng, 2, 0.1 * rs + 0.15, x_range=(-0.07, 0.23),
                                               y_range=(-0.21, 0.21), max_tries=100)
                break
            except RuntimeError:
                continue
        else:
            raise RuntimeError("could not place the grill and the plate")
        gyaw = rng.uniform(-0.4, 0.4)
        parts, colors = grill_parts()
        self.grill = add_parts(world, "grill", parts, (gp[0], gp[1], 0.0), GRILL_BODY_COLOR, mass=0.0, yaw=gyaw,
                               role="receiver", scale=rs, colors=colors,
                               size=tuple(h * rs for h in GRILL_HALF))
        reserve_footprint(world, self.grill)
        grate_top = (2 * GRILL_HALF[2] + 2 * BAR_HALF) * rs
        plate_color = COLOR_NAMES[int(rng.integers(len(COLOR_NAMES)))]
        self.plate = world.add_cylinder("plate", PLATE_R, PLATE_HH, (pp[0], pp[1], PLATE_HH), COLORS[plate_color],
                                        mass=0.0, role="receiver")
        # the two meats lie side by side along the grill's y axis, in random order, with a little jitter
        order = list(MEAT_NAMES) if rng.random() < 0.5 else list(reversed(MEAT_NAMES))
        c, s = np.cos(gyaw), np.sin(gyaw)
        self.meats = {}
        for side, m in zip((-1, 1), order):
            half, color = MEATS[m]
            lx = rng.uniform(-0.015, 0.015) * rs
            ly = side * 0.052 * rs + rng.uniform(-0.005, 0.005)
            x, y = gp[0] + c * lx - s * ly, gp[1] + s * lx + c * ly
            hz = half[2] * ms
            myaw = gyaw + rng.uniform(-0.3, 0.3)
            import pybullet as pb
            self.meats[m] = world.add_box(m, half, (x, y, grate_top + half[2] + 0.001), color, mass=0.06,
                                          orientation=pb.getQuaternionFromEuler([0, 0, myaw]), role="manipulated")
            assert abs(self.meats[m].size[2] - hz) < 1e-9

    def expert(self, world):
        meat = self.meats[self.target]
        p, q = world.pose(meat.name)
        top = p[2] + meat.size[2]
        # close across the meat's short side (its local y): the gripper closes along its own y axis
        yield self.act((p[0], p[1], top - GRASP_BELOW_TOP), fold_gripper_yaw(yaw_of(q)), open_=False)
        off = held_offset(world, meat.name)
        pp, _ = world.pose(self.plate.name)
        plate_top = pp[2] + self.plate.size[1]
        target, yaw = gripper_target(off, pp[:2], plate_top + meat.size[2] + 0.006,
                                     [yaw_of(world.pose(meat.name)[1])])
        yield self.act(target, yaw, open_=True)
        yield self.act((target[0], target[1], target[2] + 0.08), yaw, open_=True)

    def success(self, world):
        meat = self.meats[self.target]
        p, _ = world.pose(meat.name)
        pp, _ = world.pose(self.plate.name)
        on_plate = (np.linalg.norm(p[:2] - pp[:2]) < self.plate.size[0]
                    and p[2] < pp[2] + self.plate.size[1] + 2 * meat.size[2] + 0.01)
        return bool(on_plate and not world.grasped_objects())
