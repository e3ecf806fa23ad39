"""stack_cups: stack the other two cups on the cup of the named colour (black cups: the low-contrast case).

A cup is one rigid low-poly body: a base disc (cylinder) and eight wall boxes around a circle. Cups stack rim
on rim (the base disc covers the walls, so a cup rests on the rim of the one below; a much smaller cup under
MO-SIZE drops inside the base cup instead, which also counts). The expert grasps a cup by one wall with the
gripper pointing down (fingers closing across the wall), lifts it over the stack, sets it on the current top
cup and lets go: two keyframes per cup plus a final retreat (five in all).

Variations: 20 base-cup colours x 3 modes (other cups random colours / black / dark colours), so a third of
the variations have black cups besides the base cup, and the base cup itself is black in 1/20.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLOR_NAMES, COLORS, DARK_COLORS, rgba
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

CUP_R = 0.045            # wall centre-line radius
WALL_T = 0.006           # wall thickness
CUP_H = 0.06             # total height
BASE_T = 0.005           # base disc thickness
N_WALLS = 8
CUP_MASS = 0.05
CUP_FRICTION = 0.7
GRASP_DEPTH = 0.016      # grasp point below the rim
PLACE_GAP = 0.006        # drop height when setting a cup on the stack
MAXIMAL = True
MODES = ("random", "black", "dark")
X_RANGE, Y_RANGE = (-0.1, 0.24), (-0.22, 0.22)     # where the cups' centres are sampled


def _build_cup(world, name, position, yaw, color, scale, role, semantic):
    r, t, h, bt = CUP_R * scale, WALL_T * scale, CUP_H * scale, BASE_T * scale
    seg_half = (r + t / 2) * np.tan(np.pi / N_WALLS) + 0.0005 * scale
    types, halves, radii, lengths, poss, orns = [pb.GEOM_CYLINDER], [[0, 0, 0]], [r + t / 2], [bt], \
        [[0, 0, bt / 2]], [[0, 0, 0, 1]]
    for k in range(N_WALLS):
        th = 2 * np.pi * k / N_WALLS
        types.append(pb.GEOM_BOX)
        halves.append([t / 2, seg_half, (h - bt) / 2])
        radii.append(0.0)
        lengths.append(0.0)
        poss.append([r * np.cos(th), r * np.sin(th), bt + (h - bt) / 2])
        orns.append(list(pb.getQuaternionFromEuler([0, 0, th])))
    # collision: a square base plate (cheaper contacts than a cylinder; it still covers every wall)
    chalves = [[r, r, bt / 2], *halves[1:]]
    col = pb.createCollisionShapeArray([pb.GEOM_BOX] * len(types), halfExtents=chalves,
                                       collisionFramePositions=poss, collisionFrameOrientations=orns,
                                       physicsClientId=world.c)
    vis = pb.createVisualShapeArray(types, radii=radii, halfExtents=halves, lengths=lengths,
                                    visualFramePositions=poss, visualFrameOrientations=orns,
                                    rgbaColors=[rgba(color)] * len(types), physicsClientId=world.c)
    body = pb.createMultiBody(CUP_MASS, col, vis, [*position[:2], 0.0], pb.getQuaternionFromEuler([0, 0, yaw]),
                              useMaximalCoordinates=MAXIMAL,
                              physicsClientId=world.c)
    pb.changeDynamics(body, -1, lateralFriction=CUP_FRICTION, spinningFriction=0.002, rollingFriction=0.0001,
                      physicsClientId=world.c)
    obj = world.register(name, body, "compound", (r, t, h), color, role=role, semantic_color=semantic)
    obj.scale = scale
    return obj


class StackCups(Task):
    name = "stack_cups"
    n_variations = len(COLOR_NAMES) * len(MODES)
    namings = 3
    unsupported_factors = {
        "ro_color": "the receiver is the base cup, which the instruction names by colour: recolouring it "
                    "would change the task",
    }

    def _decode(self, variation: int) -> tuple[str, str]:
        return COLOR_NAMES[variation % len(COLOR_NAMES)], MODES[variation // len(COLOR_NAMES)]

    def instructions(self, variation: int) -> list[str]:
        c, _ = self._decode(variation)
        return [f"stack the other cups on top of the {c} cup", f"place two of the cups onto the {c} cup",
                f"put the remaining two cups on top of the {c} cup",
                f"pick up and set the cups down onto the {c} cup",
                f"stack the cups on the {c} one"]

    def is_wrong_object(self, world, name: str) -> bool:
        """Holding the base cup (named by its colour, the one to stack onto) or a distractor is a wrong choice."""
        obj = world.objects.get(name)
        return name == self.base.name or (obj is not None and obj.role == "distractor")

    def build(self, world, rng, variation):
        base_color, mode = self._decode(variation)
        others = [c for c in COLOR_NAMES if c != base_color]
        if mode == "black" and base_color != "black":
            colors = ["black", "black"]
        elif mode in ("black", "dark"):
            dark = [c for c in DARK_COLORS if c != base_color]
            colors = [dark[i] for i in rng.choice(len(dark), 2)]
        else:
            colors = [others[i] for i in rng.choice(len(others), 2)]
        pert = world.perturbation
        s_m = pert.scale_for("manipulated") if pert is not None else 1.0
        s_r = pert.scale_for("receiver") if pert is not None else 1.0
        r_out = (CUP_R + WALL_T / 2) * max(s_m, s_r)
        spots = self.sample_positions(rng, 3, 2 * r_out + 0.075, x_range=X_RANGE, y_range=Y_RANGE)
        yaws = rng.uniform(0, 2 * np.pi / N_WALLS, size=3)
        self.colors, self.mode = [base_color, *colors], mode     # in build order (rename)
        self.base = _build_cup(world, "cup_base", spots[0], yaws[0], COLORS[base_color], s_r, "receiver", True)
        self.cups = [_build_cup(world, f"cup_{i}", spots[1 + i], yaws[1 + i], COLORS[c], s_m, "manipulated",
                                False) for i, c in enumerate(colors)]

    def rename(self, world, k: int) -> int | None:
        """Cup ``k`` of the build order becomes the base where its colour is unique in the scene (the variation:
        its colour, the scene's mode); roles, names and the segmentation flag move with it."""
        cups = [self.base, *self.cups]
        if not 0 < k < len(cups) or self.colors.count(self.colors[k]) != 1:
            return None
        new, old = cups[k], self.base
        for obj, role, semantic in ((new, "receiver", True), (old, "manipulated", False)):
            obj.role, obj.semantic_color = role, semantic
        new.name, old.name = old.name, new.name
        world.objects[new.name], world.objects[old.name] = new, old
        self.base, self.cups = new, [c for c in cups if c is not new]
        self.colors = [self.colors[k], *(c for i, c in enumerate(self.colors) if i != k)]
        return COLOR_NAMES.index(self.colors[0]) + len(COLOR_NAMES) * MODES.index(self.mode)

    def object_region(self, world, plan=None, margin_m: float = 0.05):
        """Where a cup can stand (the layout's ranges plus a cup's outer radius), from the action space's floor
        to 0.45 m (a stack of three and the retreat above it)."""
        r = max(o.size[0] + o.size[1] / 2 for o in [self.base, *self.cups])
        return np.array([X_RANGE[0] - r, Y_RANGE[0] - r, -0.005]), np.array([X_RANGE[1] + r, Y_RANGE[1] + r, 0.45])

    def _grasp(self, world, obj):
        """Grasp pose on the wall facing the table's centre line (y = 0): position and gripper yaw."""
        p, q = world.pose(obj.name)
        r, t, h = obj.size
        cup_yaw = yaw_of(q)
        want = -np.pi / 2 if p[1] > 0 else np.pi / 2
        ths = [cup_yaw + 2 * np.pi * k / N_WALLS for k in range(N_WALLS)]
        th = min(ths, key=lambda a: abs((a - want + np.pi) % (2 * np.pi) - np.pi))
        u = np.array([np.cos(th), np.sin(th)])
        yaw = (th - np.pi / 2 + np.pi / 2) % np.pi - np.pi / 2     # closing axis (world y at yaw 0) radial
        pos = np.array([*(p[:2] + r * u), p[2] + h - GRASP_DEPTH * obj.scale])
        return pos, float(yaw)

    def expert(self, world):
        base_p, _ = world.pose(self.base.name)
        order = sorted(self.cups, key=lambda o: np.linalg.norm(world.pose(o.name)[0][:2] - base_p[:2]))
        top = self.base
        for cup in order:
            pos, yaw = self._grasp(world, cup)
            yield self.act(pos, yaw, open_=False)
            g, _ = world.robot.grasp_pose()
            cp, _ = world.pose(cup.name)
            tp, _ = world.pose(top.name)
            rim = tp[2] + top.size[2]
            target = np.array([base_p[0] + g[0] - cp[0], base_p[1] + g[1] - cp[1],
                               rim + PLACE_GAP + (g[2] - cp[2])])
            yield self.act(target, yaw, open_=True)
            top = cup
        yield self.act((target[0], target[1], target[2] + 0.1), yaw, open_=True)

    def success(self, world):
        bp, _ = world.pose(self.base.name)
        r = self.base.size[0]
        for cup in self.cups:
            p, _ = world.pose(cup.name)
            if np.linalg.norm(p[:2] - bp[:2]) > r or p[2] < bp[2] + 0.5 * BASE_T * self.base.scale:
                return False
        return not world.grasped_objects()
