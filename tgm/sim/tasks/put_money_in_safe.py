"""put_money_in_safe: put the bundle of money on the named shelf (bottom / middle / top) of a safe.

The safe is a static box with an open front and three shelves; the money is a flat box on the table. The
expert grasps the money near one end, carries it in front of the named shelf aligned with the safe's axis,
slides it in (ignore_collisions), lets go, and pushes it further in with closed fingers: the hand itself
never enters the shelf (it is 21 cm wide). Success: the money's centre lies inside the named shelf's
region and nothing is grasped.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks import _articulated_util as au
from tgm.sim.tasks._bodies import reserve_points
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

SAFE_D, SAFE_W = 0.22, 0.22
PLINTH = 0.02
SLOT = 0.07
SHELF_T = 0.01
WALL = 0.01
MONEY_HALF = (0.09, 0.028, 0.01)     # thickness is not scaled by MO-SIZE (it must fit the shelf)
GRIP_FROM_END = 0.015
SHELVES = ("bottom", "middle", "top")


def _fold(a: float) -> float:
    return float((a + np.pi / 2) % np.pi - np.pi / 2)


def _pre_insert_x(safe_scale: float, money_half_len: float) -> float:
    """The grasp point's x (safe frame) before the slide-in: the money's far end just outside the front."""
    return -SAFE_D / 2 * safe_scale - 0.015 - (2 * money_half_len - GRIP_FROM_END)


class PutMoneyInSafe(Task):
    name = "put_money_in_safe"
    n_variations = 3

    def instructions(self, variation: int) -> list[str]:
        s = SHELVES[variation]
        return [f"put the money away in the safe on the {s} shelf",
                f"leave the money on the {s} shelf on the safe", f"place the stack of money on the {s} shelf of the safe",
                f"slide the money onto the {s} shelf inside the safe"]

    def build(self, world, rng, variation):
        self.shelf = int(variation)
        side = 1 if rng.random() < 0.5 else -1
        sx, sy = rng.uniform(0.22, 0.27), side * rng.uniform(0.08, 0.14)
        # bigger safes / longer money move back so the pre-insert pose in front of the safe stays reachable
        sx += SAFE_D / 2 * (world._role_scale("receiver") - 1) + MONEY_HALF[0] * (world._role_scale("manipulated") - 1)
        syaw = float(rng.uniform(-0.3, 0.3)) - side * 0.15
        top = PLINTH + 3 * SLOT
        hz = top / 2
        parts = [((SAFE_D / 2, SAFE_W / 2, PLINTH / 2), (0, 0, PLINTH / 2)),
                 ((SAFE_D / 2, SAFE_W / 2, SHELF_T / 2), (0, 0, top - SHELF_T / 2)),
                 ((SAFE_D / 2, WALL / 2, hz), (0, SAFE_W / 2 - WALL / 2, hz)),
                 ((SAFE_D / 2, WALL / 2, hz), (0, -SAFE_W / 2 + WALL / 2, hz)),
                 ((WALL / 2, SAFE_W / 2, hz), (SAFE_D / 2 - WALL / 2, 0, hz))]
        for k in (1, 2):
            parts.append(((SAFE_D / 2, SAFE_W / 2, SHELF_T / 2), (0, 0, PLINTH + k * SLOT - SHELF_T / 2)))
        names = list(COLOR_NAMES)
        c_safe = names.pop(int(rng.integers(len(names))))
        c_money = names[int(rng.integers(len(names)))]
        self.safe = world.add_compound("safe", parts, (sx, sy, 0.0), COLORS[c_safe], mass=0.0,
                                       orientation=pb.getQuaternionFromEuler([0, 0, syaw]), role="receiver")
        ms = world._role_scale("manipulated")
        sr = world._role_scale("receiver")
        # the hand is 21 cm wide across the money: keep both ends of the money clear of the safe's footprint
        c, sn = np.cos(syaw), np.sin(syaw)
        for _ in range(200):
            mx, my = rng.uniform(0.0, 0.13), -side * rng.uniform(0.1, 0.26)
            myaw = float(rng.uniform(-0.6, 0.6))
            ends = [np.array([mx, my]) + k * MONEY_HALF[0] * ms * np.array([np.cos(myaw), np.sin(myaw)])
                    for k in (-1, 1)]
            gaps = []
            for e in ends:
                dx, dy = e[0] - sx, e[1] - sy
                lx, ly = c * dx + sn * dy, -sn * dx + c * dy
                gaps.append(np.hypot(max(abs(lx) - SAFE_D / 2 * sr, 0), max(abs(ly) - SAFE_W / 2 * sr, 0)))
            if min(gaps) > 0.13:
                break
        half = (MONEY_HALF[0] * ms, MONEY_HALF[1] * ms, MONEY_HALF[2])
        self.money = world.add_box("money", half, (mx, my, half[2]), COLORS[c_money], mass=0.02,
                                   orientation=pb.getQuaternionFromEuler([0, 0, myaw]), role="manipulated",
                                   scalable=False)
        self.money.scale = ms
        # The money is lowered to its shelf's height in front of the safe and slid in: on the bottom shelf it
        # sweeps the table there, 20 cm of it ahead of the fingers. Keep COLOSSEUM's distractors out of that
        # corridor (from behind the fingers to the front plane, the money's width plus the fingers), or the
        # money lands on one, tilts and jams against the shelf.
        x0, x1 = _pre_insert_x(sr, half[0]) - 0.03, -SAFE_D / 2 * sr
        wy = half[1] + 0.012
        n = int(np.ceil((x1 - x0) / 0.06)) + 1
        reserve_points(world, "safe_corridor",
                       [au.to_world(world, self.safe.body, (x, y, 0.0))[:2]
                        for x in np.linspace(x0, x1, n) for y in (-wy, 0.0, wy)])

    def _floor(self, k: int) -> float:
        return PLINTH + k * SLOT

    def expert(self, world):
        s = self.safe.size[0]
        body = self.safe.body
        hl, _, hh = self.money.size
        g = GRIP_FROM_END
        pos, quat = world.pose("money")
        alpha = yaw_of(quat)
        e_g = np.array([np.cos(alpha), np.sin(alpha), 0.0])
        yaw_g = _fold(alpha)
        psi = au.body_yaw(world, body)
        cands = [psi + k * np.pi for k in (-2, -1, 0, 1, 2)]
        yaw_i = min(cands, key=lambda y: abs(y - yaw_g))
        if abs(yaw_i) > np.pi / 2 + 0.35:            # keep the wrist inside its range
            yaw_i = min(cands, key=lambda y: abs(y))
        d = yaw_i - yaw_g
        e_i = np.array([np.cos(d) * e_g[0] - np.sin(d) * e_g[1], np.sin(d) * e_g[0] + np.cos(d) * e_g[1], 0])
        a_s = np.array([np.cos(psi), np.sin(psi), 0.0])
        sign = -1.0 if np.dot(e_i, a_s) > 0 else 1.0
        gz = max(hh, 0.013)
        grasp = pos + sign * (hl - g) * e_g
        grasp[2] = gz
        yield self.act(grasp, yaw_g, open_=False)
        # in the safe's frame: front plane at xf, money height on the named shelf
        xf = -SAFE_D / 2 * s
        clear = (SLOT - SHELF_T) * s - 2 * hh                     # free height above the money in the shelf
        z = self._floor(self.shelf) * s + hh + min(0.015, 0.45 * clear) + (gz - hh)
        x_in = min(xf - 0.040, (SAFE_D / 2 - WALL) * s - 0.008 - (2 * hl - g))   # hand outside, money off the back

        def at(x):
            return au.to_world(world, body, (x, 0.0, z))

        pre = at(_pre_insert_x(s, hl))
        # above the pre-insert point first (higher than the safe: the money sticks out 15 cm ahead)
        yield self.act((pre[0], pre[1], (PLINTH + 3 * SLOT) * s + 0.04), yaw_i, open_=False)
        yield self.act(pre, yaw_i, open_=False, ignore_collisions=True)
        yield self.act(at(x_in), yaw_i, open_=True, ignore_collisions=True)
        yield self.act(at(x_in - g - 0.026), yaw_i, open_=False, ignore_collisions=True)
        back = (SAFE_D / 2 - WALL) * s
        yield self.act(at(max(x_in - g - 0.01, min(xf - 0.040, back - 0.017 - 2 * hl))), yaw_i, open_=False,
                       ignore_collisions=True)
        yield self.act(at(xf - 0.09) + np.array([0, 0, 0.06]), yaw_i, open_=True, ignore_collisions=True)

    def success(self, world):
        s = self.safe.size[0]
        p = au.to_local(world, self.safe.body, world.pose("money")[0]) / s
        z0 = self._floor(self.shelf)
        inside = (-SAFE_D / 2 + 0.01 < p[0] < SAFE_D / 2 and abs(p[1]) < SAFE_W / 2 - WALL
                  and z0 < p[2] < z0 + SLOT - SHELF_T)
        return bool(inside) and not world.grasped_objects()
