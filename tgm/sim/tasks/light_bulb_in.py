"""light_bulb_in (Table I "Screw Bulb"): take the bulb from the holder of the named colour and screw it into
the lamp.

Two holders of different colours (a square plate with a ring on top) each hold a bulb standing upright: a
screw base (cylinder) under a glass capsule. The lamp is a static block with a socket (a ring of wall boxes)
on top. The expert grasps the named holder's bulb by its glass, lifts it straight out, carries it over the
lamp and lowers it straight into the socket (one lifted approach), screws it in (a clockwise quarter-turn-ish
rotation about the socket axis, seen from above), lets go and retreats: four keyframes. Screw threads are not
modelled: a step hook accumulates the bulb's rotation about its axis while it sits in the socket.

Success (RLBench's condition plus the screwing): the named bulb sits in the socket (its axis near the
socket's, its bottom below the rim, upright), it was turned by at least ``MIN_TWIST`` while seated, and
nothing is grasped.

Roles: the bulbs are ``manipulated`` (MO-*; the holders they stand in are sized with them, and the holders'
colours, which the instruction names, are never changed), the lamp is the ``receiver`` (RO-*).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from tgm.core.geometry import wrap_angle
from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._shapes import add_shapes, ring_parts, tilt
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

# bulb (origin on its axis, BULB_COM above the bottom of the screw base: PyBullet's base frame is the inertial
# frame)
BASE_R = 0.011
BASE_HH = 0.012
GLASS_R = 0.018
GLASS_HL = 0.012            # half length of the capsule's straight part
GLASS_Z = 0.050             # capsule centre above the bulb's bottom
BULB_MASS = 0.03
BULB_COM = 0.03
GRASP_Z = 0.056             # grasp point above the bulb's bottom (on the glass's straight part)
BASE_COLOR = (0.6, 0.6, 0.62)
GLASS_COLOR = (0.95, 0.95, 0.8)
# holder (origin on the table)
HOLDER_PLATE = (0.03, 0.03, 0.006)
HOLDER_RING_R = 0.016       # inner radius
HOLDER_WALL = 0.005
HOLDER_RING_HH = 0.01
# lamp (origin on the table)
LAMP_HALF = (0.045, 0.045, 0.02)
SOCKET_R = 0.021            # inner radius
SOCKET_WALL = 0.006
SOCKET_HH = 0.0125
LAMP_COLOR_CHOICES = ("silver", "gray", "white", "black")
# expert and success
SEAT_GAP = 0.002            # the bulb's bottom above the socket floor when let go
TWIST = 1.0                 # rad the expert turns the bulb
MIN_TWIST = 0.5             # rad the bulb must turn while seated
MAX_TILT = 0.3


class LightBulbIn(Task):
    name = "light_bulb_in"
    n_variations = len(COLOR_NAMES)
    unsupported_factors: ClassVar[dict[str, str]] = {}   # every factor applies

    def instructions(self, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [f"screw in the {c} light bulb", f"screw the light bulb from the {c} holder into the lamp",
                (f"pick up the light bulb from the {c} stand, lift it up to just above the lamp, then screw it "
                 f"down into the lamp in a clockwise fashion"),
                f"put the light bulb from the {c} casing into the lamp",
                f"take the bulb out of the {c} holder and screw it into the lamp"]

    # --- scene -------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        color = COLOR_NAMES[variation]
        others = [c for c in COLOR_NAMES if c != color]
        other = others[int(rng.integers(len(others)))]
        lamp_choices = [c for c in LAMP_COLOR_CHOICES if c not in (color, other)]
        lamp_color = lamp_choices[int(rng.integers(len(lamp_choices)))]
        ms = world._role_scale("manipulated")
        rs = world._role_scale("receiver")
        spots = self.sample_positions(rng, 3, 0.16, x_range=(-0.08, 0.22), y_range=(-0.22, 0.22))
        # the lamp
        lx, ly = spots[0]
        top = 2 * LAMP_HALF[2] * rs
        lamp_parts = [("box", tuple(h * rs for h in LAMP_HALF), (0.0, 0.0, LAMP_HALF[2] * rs))]
        lamp_parts += ring_parts(SOCKET_R * rs, SOCKET_WALL * rs, SOCKET_HH * rs, top + SOCKET_HH * rs)
        self.lamp = add_shapes(world, "lamp", lamp_parts, (lx, ly, 0.0), COLORS[lamp_color], mass=0.0,
                               yaw=float(rng.uniform(-np.pi, np.pi)), role="receiver", scale=rs,
                               size=(SOCKET_R * rs, top, top + 2 * SOCKET_HH * rs))
        # the holders and their bulbs
        self.bulbs, self.holders = {}, {}
        plate_top = 2 * HOLDER_PLATE[2] * ms
        for key, c, p in (("target", color, spots[1]), ("other", other, spots[2])):
            parts = [("box", tuple(h * ms for h in HOLDER_PLATE), (0.0, 0.0, HOLDER_PLATE[2] * ms))]
            parts += ring_parts(HOLDER_RING_R * ms, HOLDER_WALL * ms, HOLDER_RING_HH * ms,
                                plate_top + HOLDER_RING_HH * ms)
            self.holders[key] = add_shapes(world, f"holder_{c}", parts, (p[0], p[1], 0.0), COLORS[c], mass=0.0,
                                           yaw=float(rng.uniform(-np.pi, np.pi)), scale=ms, semantic_color=True)
            bulb_parts = [("cyl", (BASE_R * ms, BASE_HH * ms), (0.0, 0.0, (BASE_HH - BULB_COM) * ms)),
                          ("capsule", (GLASS_R * ms, GLASS_HL * ms), (0.0, 0.0, (GLASS_Z - BULB_COM) * ms))]
            self.bulbs[key] = add_shapes(world, f"bulb_{key}", bulb_parts,
                                         (p[0], p[1], plate_top + BULB_COM * ms + 0.0005),
                                         GLASS_COLOR, mass=BULB_MASS, yaw=float(rng.uniform(-np.pi, np.pi)),
                                         role="manipulated", friction=1.0, colors=[BASE_COLOR, GLASS_COLOR],
                                         scale=ms,
                                         size=(BASE_R * ms, GLASS_R * ms, (GLASS_Z + GLASS_HL + GLASS_R) * ms))
        self.targets = [self.bulbs["target"].name]   # holding the other bulb is a wrong-object choice
        self.twisted = 0.0
        self._last_yaw = None
        world.step_hooks.append(self._twist_hook)

    # --- the screwing ------------------------------------------------------------------------------------
    def _bottom(self, p, bulb) -> float:
        return float(p[2] - BULB_COM * bulb.scale)

    def _seated(self, world, p, q) -> bool:
        lp, _ = world.pose(self.lamp.name)
        z = self._bottom(p, self.bulbs["target"])
        inner_r, floor, rim = self.lamp.size
        return bool(np.linalg.norm(p[:2] - lp[:2]) < 0.6 * inner_r and z < rim - 0.005
                    and z > floor - 0.005 and tilt(q) < MAX_TILT)

    def _twist_hook(self, world) -> None:
        p, q = world.pose(self.bulbs["target"].body)
        if not self._seated(world, p, q):
            self._last_yaw = None
            return
        yaw = yaw_of(q)
        if self._last_yaw is not None:
            self.twisted += abs(wrap_angle(yaw - self._last_yaw))
        self._last_yaw = yaw

    # --- expert ------------------------------------------------------------------------------------------
    def expert(self, world):
        bulb = self.bulbs["target"]
        s = bulb.scale
        p, _ = world.pose(bulb.name)
        yaw0 = 0.5
        yield self.act((p[0], p[1], self._bottom(p, bulb) + GRASP_Z * s), yaw0, open_=False)
        g, _ = world.robot.grasp_pose()
        bp, _ = world.pose(bulb.name)
        bp[2] = self._bottom(bp, bulb)
        d = g - bp                        # grasp frame relative to the bulb's bottom centre
        lp, _ = world.pose(self.lamp.name)
        _, floor, rim = self.lamp.size
        # a lifted approach: straight up out of the holder, over to the lamp, straight down into the socket
        # (the motion layer lifts 6 cm above the higher end: the bulb's bottom passes >= 3 cm above the rim)
        down = (lp[0] + d[0], lp[1] + d[1], floor + SEAT_GAP + d[2])
        yield self.act(down, yaw0, open_=False)
        yield self.act(down, yaw0 - TWIST, open_=True, ignore_collisions=True)
        yield self.act((down[0], down[1], rim + 0.08), yaw0 - TWIST, open_=True)

    # --- success -----------------------------------------------------------------------------------------
    def success(self, world):
        p, q = world.pose(self.bulbs["target"].name)
        return bool(self._seated(world, p, q) and self.twisted >= MIN_TWIST and not world.grasped_objects())
