"""turn_tap: turn the left or the right handle of a tap by more than 75 degrees.

The tap is articulated: a base with a spout and two lever handles on vertical revolute joints. Each lever
points towards the robot when closed and opens outwards (the left one towards +y, the right one towards -y
in the tap's frame). The expert closes its fingers above the lever, lowers them beside it and pushes the
lever round along an arc in three straight Cartesian moves (ignore_collisions), then lifts away.
Success: the named lever's joint is past ``TURN_THRESHOLD`` in its opening direction, nothing grasped.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks import _articulated_util as au
from tgm.sim.tasks.base import Task

TURN_THRESHOLD = np.deg2rad(75)
HUB_Y = 0.08
HUB_Z = 0.075
LEVER_L = 0.09
PUSH_R = 0.065
PUSH_Z = 0.083
# finger angles along the arc (in the opening direction); the lever ends about 0.34 rad ahead of the finger
PUSH_ANGLES = (-0.5, 0.25, 0.8, 1.3)
SIDES = ("left", "right")


class TurnTap(Task):
    name = "turn_tap"
    n_variations = 2
    unsupported_factors = {
        "ro_color": "turn_tap has no receiver object (the tap is the manipulated object)",
        "ro_texture": "turn_tap has no receiver object",
        "ro_size": "turn_tap has no receiver object",
    }

    def instructions(self, variation: int) -> list[str]:
        s = SIDES[variation]
        return [f"turn {s} tap", f"rotate the {s} tap", f"turn the {s} handle of the tap",
                f"grasp the {s} tap handle and turn it"]

    def build(self, world, rng, variation):
        self.side = int(variation)
        x, y = rng.uniform(0.12, 0.2), rng.uniform(-0.08, 0.08)
        yaw = float(rng.uniform(-0.3, 0.3))
        color = COLORS[COLOR_NAMES[rng.integers(len(COLOR_NAMES))]]
        base = [((0.035, 0.13, 0.03), (0.0, 0.0, 0.03)),                 # body
                ((0.04, 0.012, 0.011), (-0.05, 0.0, 0.045)),               # spout
                ((0.008, 0.012, 0.012), (-0.085, 0.0, 0.028)),             # spout mouth
                ((0.012, 0.012, 0.0075), (0.0, HUB_Y, 0.0675)),            # posts
                ((0.012, 0.012, 0.0075), (0.0, -HUB_Y, 0.0675))]
        lever = [((0.014, 0.014, 0.01), (0.0, 0.0, 0.01)),
                 ((LEVER_L / 2, 0.008, 0.008), (-LEVER_L / 2, 0.0, 0.01))]
        links = []
        for sigma, hy in ((-1, HUB_Y), (1, -HUB_Y)):                    # left opens to -angle, right to +
            lim = (-1.9, 0.05) if sigma < 0 else (-0.05, 1.9)
            links.append(au.LinkSpec(lever, (0.0, hy, HUB_Z), pb.JOINT_REVOLUTE, axis=(0, 0, 1), limits=lim,
                                     mass=0.05, friction_force=0.3))
        self.tap, self.art = au.build_articulated(world, "tap", base, links, (x, y, 0.0), yaw, color,
                                                  role="manipulated")

    def _sigma(self) -> int:
        return -1 if self.side == 0 else 1

    def expert(self, world):
        s = self.art.scale
        sigma = self._sigma()
        body = self.tap.body
        yaw = au.body_yaw(world, body)
        hub = np.array([0.0, HUB_Y if self.side == 0 else -HUB_Y, 0.0])
        g_yaw = yaw + np.pi / 2 if yaw < 0 else yaw - np.pi / 2      # closing axis along the closed lever

        def point(phi, z=PUSH_Z):
            local = (hub + PUSH_R * np.array([-np.cos(phi), -np.sin(phi), 0.0])) * s
            local[2] = z * s
            return au.to_world(world, body, local)

        angles = [sigma * a for a in PUSH_ANGLES]
        start = point(angles[0])
        yield self.act(start + np.array([0, 0, 0.05]), g_yaw, open_=False)
        yield self.act(start, g_yaw, open_=False, ignore_collisions=True)
        for a in angles[1:]:
            yield self.act(point(a), g_yaw, open_=False, ignore_collisions=True)
        yield self.act(point(angles[-1]) + np.array([0, 0, 0.08]), g_yaw, open_=True)

    def angle(self, world) -> float:
        """The named lever's rotation in its opening direction (radians)."""
        return self._sigma() * au.joint_position(world, self.tap.body, self.side)

    def success(self, world):
        return self.angle(world) > TURN_THRESHOLD and not world.grasped_objects()
