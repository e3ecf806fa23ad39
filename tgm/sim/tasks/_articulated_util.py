"""Helpers for the articulated tasks (open_drawer, put_item_in_drawer, turn_tap, put_money_in_safe).

``build_articulated`` makes a fixed-base multibody from boxes with prismatic / revolute links, scaled as a
whole by the perturbation's size factor for its role (MO-SIZE / RO-SIZE), and registers it with the world.
``build_cabinet`` is the stepped chest of three drawers shared by the drawer tasks.

Why a *stepped* cabinet: the Panda's hand is 21 cm wide along the closing axis and reaches 3.5-13.5 cm above
the grasp point, and this project's IK (null space pulled to the pointing-down rest pose) does not reach
horizontal grasps reliably. A top-down grasp of a fin handle therefore needs free space above the handle:
each lower drawer protrudes ``STEP`` further than the one above, so the hand never meets the drawers above.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from tgm.sim.colors import rgba
from tgm.sim.world import yaw_of


@dataclass
class LinkSpec:
    parts: list                      # [(half_extents, offset)] in the link frame (unscaled)
    joint_pos: tuple                 # joint (= link frame) position in the base frame (unscaled)
    joint_type: int                  # pb.JOINT_PRISMATIC | pb.JOINT_REVOLUTE | pb.JOINT_FIXED
    axis: tuple = (1.0, 0.0, 0.0)
    limits: tuple = (0.0, 0.0)       # prismatic limits are scaled with the body, revolute ones are not
    mass: float = 0.2
    friction_force: float = 2.0      # joint friction (velocity motor with target 0)
    color: tuple | None = None


@dataclass
class Articulated:
    body: int
    scale: float
    n_links: int
    dims: dict = field(default_factory=dict)


def _shape(c, parts, scale, color):
    halves = [[h * scale for h in p[0]] for p in parts]
    offsets = [[o * scale for o in p[1]] for p in parts]
    n = len(parts)
    col = pb.createCollisionShapeArray([pb.GEOM_BOX] * n, halfExtents=halves, collisionFramePositions=offsets,
                                       physicsClientId=c)
    vis = pb.createVisualShapeArray([pb.GEOM_BOX] * n, halfExtents=halves, visualFramePositions=offsets,
                                    rgbaColors=[rgba(color)] * n, physicsClientId=c)
    return col, vis


def build_articulated(world, name: str, base_parts: list, links: list[LinkSpec], position, yaw: float,
                      color, role: str | None, friction: float = 1.0, semantic_color: bool = False):
    """A fixed-base multibody; the base frame sits at ``position`` (z = 0: on the table) rotated by ``yaw``.
    Returns (Obj, Articulated)."""
    c = world.c
    s = world._role_scale(role)
    bcol, bvis = _shape(c, base_parts, s, color)
    lcol, lvis, lpos, ltype, laxis = [], [], [], [], []
    for ln in links:
        col, vis = _shape(c, ln.parts, s, ln.color or color)
        lcol.append(col), lvis.append(vis)
        lpos.append([v * s for v in ln.joint_pos])
        ltype.append(ln.joint_type), laxis.append(list(ln.axis))
    n = len(links)
    body = pb.createMultiBody(
        baseMass=0, baseCollisionShapeIndex=bcol, baseVisualShapeIndex=bvis, basePosition=list(position),
        baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]),
        linkMasses=[ln.mass for ln in links], linkCollisionShapeIndices=lcol, linkVisualShapeIndices=lvis,
        linkPositions=lpos, linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n, linkJointTypes=ltype,
        linkJointAxis=laxis, physicsClientId=c)
    pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=c)
    for j, ln in enumerate(links):
        lo, hi = ln.limits
        if ln.joint_type == pb.JOINT_PRISMATIC:
            lo, hi = lo * s, hi * s
        pb.changeDynamics(body, j, lateralFriction=friction, jointLowerLimit=lo, jointUpperLimit=hi,
                          jointLimitForce=500, linearDamping=0.5, angularDamping=0.5, physicsClientId=c)
        pb.setJointMotorControl2(body, j, pb.VELOCITY_CONTROL, targetVelocity=0, force=ln.friction_force,
                                 physicsClientId=c)
    obj = world.register(name, body, "multibody", (s,), color, role=role, links=[-1, *range(n)],
                         semantic_color=semantic_color)
    obj.scale = s
    return obj, Articulated(body, s, n)


def joint_position(world, body: int, joint: int) -> float:
    return float(pb.getJointState(body, joint, physicsClientId=world.c)[0])


def base_frame(world, body: int):
    p, q = pb.getBasePositionAndOrientation(body, physicsClientId=world.c)
    return np.array(p), np.array(q)


def to_world(world, body: int, local) -> np.ndarray:
    p, q = base_frame(world, body)
    return np.array(pb.multiplyTransforms(p, q, list(local), [0, 0, 0, 1])[0])


def to_local(world, body: int, point, link: int = -1) -> np.ndarray:
    """``point`` (world) in the frame of ``link`` (-1 = base)."""
    if link == -1:
        p, q = base_frame(world, body)
    else:
        st = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=world.c)
        p, q = st[4], st[5]
    ip, iq = pb.invertTransform(list(p), list(q))
    return np.array(pb.multiplyTransforms(ip, iq, list(point), [0, 0, 0, 1])[0])


def body_yaw(world, body: int) -> float:
    return yaw_of(base_frame(world, body)[1])


# --- the stepped chest of three drawers --------------------------------------------------------------------
# Cabinet frame: origin at the back wall's bottom centre, -x is the front (towards the robot at yaw 0).
CAB_W = 0.20          # width (y)
CAB_H = 0.07          # height of one drawer section
CAB_D = 0.15          # depth of the top section
STEP = 0.065          # each lower section protrudes this much further
PLINTH = 0.012
WALL = 0.01
FIN = (0.045, 0.012, 0.026)   # handle fin: protrusion (x), thickness (y), height (z)
FACE_PROUD = 0.01     # the drawer front sits this far in front of its section
PULL_LIMIT = 0.17
DRAWER_NAMES = ("bottom", "middle", "top")


def section_depth(i: int) -> float:
    return CAB_D + (2 - i) * STEP


def drawer_geometry(i: int) -> dict:
    """Unscaled geometry of drawer i (0 = bottom) in its link frame (origin: front panel's back face centre,
    at the section's front plane, at the drawer's mid height)."""
    hd = CAB_H - WALL - 0.006
    wi = CAB_W - 2 * WALL - 0.006
    L = section_depth(i) - 2 * WALL - 0.01          # interior length (x)
    hs = hd * 0.75                                  # side / back wall height
    zc = PLINTH + (i + 0.5) * CAB_H
    return {"hd": hd, "wi": wi, "L": L, "hs": hs, "zc": zc, "x_front": -section_depth(i)}


def build_cabinet(world, name: str, position, yaw: float, color, role: str, drawer_friction: float = 3.0):
    base = []
    d = [section_depth(i) for i in range(3)]
    # plinth and the four horizontal plates (floor of section 0 ... roof of section 2)
    base.append(((d[0] / 2, CAB_W / 2, PLINTH / 2), (-d[0] / 2, 0, PLINTH / 2)))
    for k in range(4):
        dk = d[max(k - 1, 0)]
        z = PLINTH + k * CAB_H
        base.append(((dk / 2, CAB_W / 2, WALL / 2), (-dk / 2, 0, z)))
    for i in range(3):
        zc = PLINTH + (i + 0.5) * CAB_H
        for sy in (-1, 1):
            base.append(((d[i] / 2, WALL / 2, CAB_H / 2), (-d[i] / 2, sy * (CAB_W / 2 - WALL / 2), zc)))
        base.append(((WALL / 2, CAB_W / 2, CAB_H / 2), (-WALL / 2, 0, zc)))
    links = []
    for i in range(3):
        g = drawer_geometry(i)
        hd, wi, L, hs = g["hd"], g["wi"], g["L"], g["hs"]
        parts = [
            ((FACE_PROUD / 2, wi / 2 + WALL / 2, hd / 2), (-FACE_PROUD / 2, 0, 0)),                   # front
            ((L / 2, wi / 2, WALL / 2), (L / 2, 0, -hd / 2 + WALL / 2)),                             # floor
            ((L / 2, WALL / 2, hs / 2), (L / 2, wi / 2 - WALL / 2, -hd / 2 + hs / 2)),               # sides
            ((L / 2, WALL / 2, hs / 2), (L / 2, -wi / 2 + WALL / 2, -hd / 2 + hs / 2)),
            ((WALL / 2, wi / 2, hs / 2), (L - WALL / 2, 0, -hd / 2 + hs / 2)),                       # back
            ((FIN[0] / 2, FIN[1] / 2, FIN[2] / 2), (-FACE_PROUD - FIN[0] / 2, 0, 0.004)),            # fin
        ]
        links.append(LinkSpec(parts, (g["x_front"], 0.0, g["zc"]), pb.JOINT_PRISMATIC, axis=(-1, 0, 0),
                              limits=(0.0, PULL_LIMIT), mass=0.3, friction_force=drawer_friction,
                              color=tuple(0.7 * v + 0.1 for v in color)))   # drawers a shade darker
    obj, art = build_articulated(world, name, base, links, position, yaw, color, role)
    return obj, art


def cabinet_fin_grasp(world, body: int, scale: float, i: int) -> np.ndarray:
    """World position of the grasp point on drawer i's fin (current drawer state)."""
    st = pb.getLinkState(body, i, computeForwardKinematics=True, physicsClientId=world.c)
    local = np.array([-FACE_PROUD - 0.031, 0.0, 0.008]) * scale
    return np.array(pb.multiplyTransforms(st[4], st[5], list(local), [0, 0, 0, 1])[0])


def point_in_drawer(world, body: int, scale: float, i: int, point, margin: float = 0.0) -> bool:
    g = drawer_geometry(i)
    p = to_local(world, body, point, link=i) / scale
    return bool(0.0 + margin < p[0] < g["L"] - margin and abs(p[1]) < g["wi"] / 2 - margin
                and -g["hd"] / 2 < p[2] < g["hd"] / 2 + 0.01)
