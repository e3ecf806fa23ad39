"""place_wine_at_rack_location: put the wine bottle into the left, middle or right slot of the wine rack.

The rack is a static wooden crate of three upright cells (a base board, a front and a back board and four
cross boards); the bottle (a body, shoulder and neck of cylinders, one rigid body) stands on the table beside
it. Left / middle / right are the rack's cells as seen from the robot (the rack faces the robot, so its local
+y cell is the left one). The expert grasps the neck from above, carries the bottle over the named cell (a
lifted approach), lowers it straight in and lets go. Success (RLBench's condition: the bottle is detected in
the named slot): the bottle stands upright inside the named cell, below its rim, and nothing is grasped.

Variations: the slot (3).
"""

from __future__ import annotations

import numpy as np

from tgm.core.geometry import down_quat
from tgm.sim.colors import COLORS
from tgm.sim.tasks._bodies import (
    add_parts,
    gripper_target,
    held_offset,
    reserve_footprint,
    role_scale,
)
from tgm.sim.tasks._shapes import rot2, tilt
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

SLOTS = ("left", "middle", "right")
SLOT_SIDE = {"left": 1, "middle": 0, "right": -1}     # the cell's index along the rack's local +y

# bottle (metres, origin at its centre of mass, ORIGIN_H above the bottom)
BODY_R, BODY_HH = 0.026, 0.055
SHOULDER_R, SHOULDER_HH = 0.018, 0.01
NECK_R, NECK_HH = 0.011, 0.03
ORIGIN_H = 0.06
BOTTLE_H = 2 * BODY_HH + 2 * SHOULDER_HH + 2 * NECK_HH
BOTTLE_MASS = 0.08
BOTTLE_FRICTION = 1.0
GLASS_COLORS = ("green", "maroon", "olive", "teal", "navy", "black")   # wine-bottle glass

# rack (before RO-SIZE): cell inner half extents, board thickness, height
CELL_HALF = 0.038
BOARD_T = 0.006
BASE_T = 0.008
WALL_H = 0.07
RACK_COLOR = (0.55, 0.36, 0.2)
CLEARANCE = 0.016          # the least gap between a bottle and a cell's boards, whatever the two scales
GRASP_BELOW_TOP = 0.024    # grasp point below the neck's top (the pads hold most of the neck)
ABOVE_RIM = 0.02          # the bottle's bottom clears the rim by this much on the way over
DROP = 0.006               # released this far above the cell's floor


def rack_parts(cell: float) -> list[tuple]:
    """The rack's boards around three cells of inner half width ``cell`` (unscaled units, origin on the table)."""
    pitch = 2 * cell + BOARD_T
    half_y = 1.5 * pitch + BOARD_T / 2
    half_x = cell + BOARD_T
    wall_z = BASE_T + WALL_H / 2
    parts = [("box", (half_x, half_y, BASE_T / 2), (0.0, 0.0, BASE_T / 2))]
    for sx in (-1, 1):   # front and back boards
        parts.append(("box", (BOARD_T / 2, half_y, WALL_H / 2), (sx * (cell + BOARD_T / 2), 0.0, wall_z)))
    for k in range(4):   # cross boards: two outer sides and two dividers
        y = (k - 1.5) * pitch
        parts.append(("box", (cell, BOARD_T / 2, WALL_H / 2), (0.0, y, wall_z)))
    return parts


def bottle_parts() -> list[tuple]:
    """Body, shoulder and neck (unscaled, about the bottle's origin ORIGIN_H above its bottom)."""
    z0 = -ORIGIN_H
    return [("cyl", (BODY_R, BODY_HH), (0.0, 0.0, z0 + BODY_HH)),
            ("cyl", (SHOULDER_R, SHOULDER_HH), (0.0, 0.0, z0 + 2 * BODY_HH + SHOULDER_HH)),
            ("cyl", (NECK_R, NECK_HH), (0.0, 0.0, z0 + 2 * BODY_HH + 2 * SHOULDER_HH + NECK_HH))]


class PlaceWineAtRackLocation(Task):
    name = "place_wine_at_rack_location"
    n_variations = len(SLOTS)

    def instructions(self, variation: int) -> list[str]:
        s = SLOTS[variation]
        return [f"put the wine bottle in the {s} slot of the rack",
                f"stack the wine bottle to the {s} of the rack" if s != "middle"
                else "stack the wine bottle in the middle of the rack",
                f"place the bottle of wine in the {s} compartment of the wine rack",
                f"pick up the wine and put it away in the {s} section of the rack",
                f"slide the bottle into the {s} cell of the wine rack"]

    def build(self, world, rng, variation):
        self.slot = SLOTS[variation]
        rs = role_scale(world, "receiver")
        ms = role_scale(world, "manipulated")
        # the cells are scaled with the rack but never so small that the (scaled) bottle cannot go in
        cell = max(CELL_HALF, (BODY_R * ms + CLEARANCE) / rs)
        self.cell = cell * rs
        self.pitch = (2 * cell + BOARD_T) * rs
        self.rim = (BASE_T + WALL_H) * rs
        self.floor = BASE_T * rs
        half_x, half_y = (cell + BOARD_T) * rs, (1.5 * (2 * cell + BOARD_T) + BOARD_T / 2) * rs
        rx, ry = rng.uniform(0.12, 0.2), rng.uniform(-0.1, 0.1)
        ryaw = rng.uniform(-0.35, 0.35)
        self.rack_yaw = ryaw
        self.rack = add_parts(world, "wine_rack", rack_parts(cell), (rx, ry, 0.0), RACK_COLOR, mass=0.0, yaw=ryaw,
                              role="receiver", scale=rs, size=(half_x, half_y, self.rim))
        reserve_footprint(world, self.rack)
        # the bottle stands on the table clear of the rack, its neck within a top-down grasp's reach
        r_out = BODY_R * ms
        top = BOTTLE_H * ms
        for _ in range(1000):
            bx, by = rng.uniform(-0.12, 0.24), rng.uniform(-0.26, 0.26)
            local = rot2(ryaw).T @ (np.array([bx, by]) - np.array([rx, ry]))
            if abs(local[0]) < half_x + r_out + 0.05 and abs(local[1]) < half_y + r_out + 0.05:
                continue
            if world.reachable((bx, by, top - GRASP_BELOW_TOP * ms), down_quat(0.0)):
                break
        else:
            raise RuntimeError("could not place the wine bottle")
        glass = GLASS_COLORS[int(rng.integers(len(GLASS_COLORS)))]
        self.bottle = add_parts(world, "wine_bottle", bottle_parts(), (bx, by, ORIGIN_H * ms), COLORS[glass],
                                mass=BOTTLE_MASS, yaw=float(rng.uniform(-np.pi, np.pi)), role="manipulated",
                                scale=ms, friction=BOTTLE_FRICTION, size=(BODY_R * ms, BOTTLE_H * ms))

    def cell_center(self, world) -> np.ndarray:
        p, q = world.pose(self.rack.name)
        return p[:2] + rot2(yaw_of(q)) @ np.array([0.0, SLOT_SIDE[self.slot] * self.pitch])

    def expert(self, world):
        s = self.bottle.scale
        p, _ = world.pose(self.bottle.name)
        neck_top = p[2] + (BOTTLE_H - ORIGIN_H) * s
        yield self.act((p[0], p[1], neck_top - GRASP_BELOW_TOP * s), 0.0, open_=False)
        off = held_offset(world, self.bottle.name)
        c = self.cell_center(world)
        opts = [yaw_of(world.pose(self.bottle.name)[1])]    # a cylinder: keep the wrist's heading
        above, yaw = gripper_target(off, c, self.rim + ABOVE_RIM + ORIGIN_H * s, opts)
        yield self.act(above, yaw, open_=False)
        # the carry may have swung the bottle a little in the grasp: aim the descent with where it hangs now
        off = held_offset(world, self.bottle.name)
        down, _ = gripper_target(off, c, self.floor + DROP + ORIGIN_H * s, [yaw_of(world.pose(self.bottle.name)[1])])
        yield self.act(down, yaw, open_=True, ignore_collisions=True)
        yield self.act((down[0], down[1], down[2] + 0.1), yaw, open_=True)

    def in_slot(self, world, slot: str) -> bool:
        p, q = world.pose(self.bottle.name)
        rp, rq = world.pose(self.rack.name)
        local = rot2(yaw_of(rq)).T @ (p[:2] - rp[:2])
        bottom = p[2] - ORIGIN_H * self.bottle.scale
        return bool(abs(local[0]) < self.cell and abs(local[1] - SLOT_SIDE[slot] * self.pitch) < self.cell
                    and bottom < self.rim - 0.02 and tilt(q) < 0.35)

    def success(self, world):
        return self.in_slot(world, self.slot) and not world.grasped_objects()
