"""push_buttons: push the named coloured buttons in the named order (order matters).

Three buttons stand on the table, each a fixed square housing with a coloured cylindrical cap on a short
prismatic joint that a weak position motor pushes back up (a spring). A step hook records every button whose
cap passes the press threshold, in order; success is the recorded order equal to the instruction's order (a
wrong or extra button fails). The expert closes the gripper above each button in turn and presses straight
down (ignore_collisions=True): two keyframes per button plus a final retreat.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS, rgba
from tgm.sim.tasks.base import Task

N_BUTTONS = 3
HOUSING_HALF = (0.035, 0.035, 0.01)
CAP_RADIUS = 0.022
CAP_HALF_H = 0.01
CAP_REST = 0.008             # cap centre above the housing top at rest
TRAVEL = 0.015               # joint range [-TRAVEL, 0]
PRESS_THRESHOLD = 0.008      # a press: the cap is more than this below its rest position
RELEASE_THRESHOLD = 0.003
SPRING_FORCE = 4.0
FINGERTIP_BELOW_GRASP = 0.011
N_VARIATIONS = 60


def _ordinal_list(colors: list[str]) -> str:
    if len(colors) == 1:
        return f"the {colors[0]} button"
    return ", then ".join(f"the {c} button" for c in colors)


class PushButtons(Task):
    name = "push_buttons"
    n_variations = N_VARIATIONS
    unsupported_factors = {
        "ro_color": "no receiver object: buttons are only pushed",
        "ro_texture": "no receiver object: buttons are only pushed",
        "ro_size": "no receiver object: buttons are only pushed",
    }

    def _decode(self, variation: int) -> tuple[list[str], list[str]]:
        """(colours to push in order, colours of the other buttons)."""
        count = 1 + variation % 3
        idx = np.random.default_rng(9173 + variation).choice(len(COLOR_NAMES), N_BUTTONS, replace=False)
        colors = [COLOR_NAMES[i] for i in idx]
        return colors[:count], colors[count:]

    def instructions(self, variation: int) -> list[str]:
        order, _ = self._decode(variation)
        if len(order) == 1:
            c = order[0]
            return [f"push the {c} button", f"press the {c} button", f"push down the {c} button",
                    f"press down on the {c} button"]
        names = " and ".join([", ".join(order[:-1]), order[-1]])
        return [f"push {_ordinal_list(order)}", f"press {_ordinal_list(order)}",
                f"push the {names} buttons in that order",
                f"first press the {order[0]} button, then " + ", then ".join(f"the {c} one" for c in order[1:]),
                f"press the buttons in this order: {', '.join(order)}"]

    def build(self, world, rng, variation):
        order, others = self._decode(variation)
        colors = [*order, *others]
        s = world.perturbation.scale_for("manipulated") if world.perturbation is not None else 1.0
        self.scale = s
        spots = self.sample_positions(rng, N_BUTTONS, 0.13 * s, x_range=(-0.08, 0.25), y_range=(-0.22, 0.22))
        perm = rng.permutation(N_BUTTONS)
        self.order = [f"button_{c}" for c in order]
        self.buttons: dict[str, int] = {}
        self.cap_top: dict[str, float] = {}
        hx, hy, hz = (h * s for h in HOUSING_HALF)
        r, chh, rest, travel = CAP_RADIUS * s, CAP_HALF_H * s, CAP_REST * s, TRAVEL * s
        for k, i in enumerate(perm):
            c = colors[i]
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
            hcol = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=world.c)
            hvis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=rgba((0.3, 0.3, 0.32)),
                                        physicsClientId=world.c)
            ccol = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=2 * chh, physicsClientId=world.c)
            cvis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=2 * chh, rgbaColor=rgba(COLORS[c]),
                                        physicsClientId=world.c)
            body = pb.createMultiBody(
                0, hcol, hvis, [*spots[k], hz], pb.getQuaternionFromEuler([0, 0, yaw]),
                linkMasses=[0.02], linkCollisionShapeIndices=[ccol], linkVisualShapeIndices=[cvis],
                linkPositions=[[0, 0, hz + rest]], linkOrientations=[[0, 0, 0, 1]],
                linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
                linkParentIndices=[0], linkJointTypes=[pb.JOINT_PRISMATIC], linkJointAxis=[[0, 0, 1]],
                physicsClientId=world.c)
            pb.changeDynamics(body, 0, jointLowerLimit=-travel, jointUpperLimit=0.0, lateralFriction=1.0,
                              physicsClientId=world.c)
            pb.setJointMotorControl2(body, 0, pb.POSITION_CONTROL, targetPosition=0.0, force=SPRING_FORCE,
                                     positionGain=0.2, physicsClientId=world.c)
            name = f"button_{c}"
            world.register(name, body, "multibody", (r, chh), COLORS[c], role="manipulated", links=[0],
                           semantic_color=True)
            world.register(f"{name}_housing", body, "multibody", (hx, hy, hz), (0.3, 0.3, 0.32),
                           role="manipulated", links=[-1])
            self.buttons[name] = body
            self.cap_top[name] = 2 * hz + rest + chh
        self.pressed: list[str] = []
        down = {n: False for n in self.buttons}
        thr, rel = PRESS_THRESHOLD * s, RELEASE_THRESHOLD * s

        def track(w, buttons=self.buttons, pressed=self.pressed):
            for n, b in buttons.items():
                q = pb.getJointState(b, 0, physicsClientId=w.c)[0]
                if not down[n] and q < -thr:
                    down[n] = True
                    pressed.append(n)
                elif down[n] and q > -rel:
                    down[n] = False

        world.step_hooks.append(track)

    def expert(self, world):
        s = self.scale
        for name in self.order:
            p, _ = world.pose(self.buttons[name])
            top = self.cap_top[name]
            yield self.act((p[0], p[1], top + FINGERTIP_BELOW_GRASP + 0.03), 0.0, open_=False)
            yield self.act((p[0], p[1], top + FINGERTIP_BELOW_GRASP - 0.012 * s), 0.0, open_=False,
                           ignore_collisions=True)
        yield self.act((p[0], p[1], top + FINGERTIP_BELOW_GRASP + 0.08), 0.0, open_=False)

    def success(self, world):
        return self.pressed == self.order
