"""Rigid bodies made of primitive parts, shared by the tasks that build their own objects (racks, tools, bulbs,
insertion pieces), and the planar-frame helpers those tasks use."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import COLORS, rgba
from tgm.sim.world import Obj, World

MAX_SHAPES = 16   # PyBullet's limit per shape array (more crash createVisualShapeArray)
_GEOM = {"box": pb.GEOM_BOX, "cyl": pb.GEOM_CYLINDER, "capsule": pb.GEOM_CAPSULE, "sphere": pb.GEOM_SPHERE}


def quat_rpy(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> list[float]:
    return list(pb.getQuaternionFromEuler([roll, pitch, yaw]))


def _orientation(o) -> list[float]:
    """A part's orientation: a yaw (number), Euler angles (3) or a quaternion (4)."""
    if np.isscalar(o):
        return quat_rpy(yaw=float(o))
    o = [float(v) for v in o]
    return o if len(o) == 4 else quat_rpy(*o)


def add_shapes(world: World, name: str, parts: list[tuple], position, color, *, mass: float,
               yaw: float = 0.0, role: str | None = None, friction: float = 1.0, size: tuple = (),
               scale: float = 1.0, colors: list | None = None, semantic_color: bool = False,
               com=(0.0, 0.0, 0.0)) -> Obj:
    """One rigid body of parts ``(kind, dims, offset[, orientation])`` in metres (already scaled) in the body
    frame, whose origin is ``position`` (``mass`` 0: static; ``com``: the inertial frame's offset from it). Kinds: "box" (half
    extents), "cyl" / "capsule" (radius, half length of the straight part), "sphere" (radius,). ``scale`` and
    ``size`` are stored on the Obj. A static body may have more than 16 parts: the extra chunks become fixed
    links, recoloured with the base through ``Obj.links``."""
    types, halves, radii, lengths, offs, orns, cols = [], [], [], [], [], [], []
    for i, part in enumerate(parts):
        kind, dims, off = part[0], part[1], part[2]
        if kind not in _GEOM:
            raise ValueError(f"unknown part kind {kind!r}")
        types.append(_GEOM[kind])
        halves.append([float(h) for h in dims] if kind == "box" else [0.0, 0.0, 0.0])
        radii.append(0.0 if kind == "box" else float(dims[0]))
        lengths.append(2.0 * float(dims[1]) if kind in ("cyl", "capsule") else 0.0)
        offs.append([float(o) for o in off])
        orns.append(_orientation(part[3]) if len(part) > 3 else [0.0, 0.0, 0.0, 1.0])
        cols.append(rgba(colors[i] if colors is not None else color))
    if not types:
        raise ValueError(f"{name}: no parts")
    c = world.c
    chunks = [list(range(i, min(i + MAX_SHAPES, len(types)))) for i in range(0, len(types), MAX_SHAPES)]
    if len(chunks) > 1 and mass > 0:
        raise ValueError(f"{name}: a dynamic body may have at most {MAX_SHAPES} parts")
    col_ids, vis_ids = [], []
    for idx in chunks:
        def pick(xs, idx=idx):
            return [xs[i] for i in idx]

        col_ids.append(pb.createCollisionShapeArray(
            pick(types), radii=pick(radii), halfExtents=pick(halves), lengths=pick(lengths),
            collisionFramePositions=pick(offs), collisionFrameOrientations=pick(orns), physicsClientId=c))
        vis_ids.append(pb.createVisualShapeArray(
            pick(types), radii=pick(radii), halfExtents=pick(halves), lengths=pick(lengths),
            visualFramePositions=pick(offs), visualFrameOrientations=pick(orns), rgbaColors=pick(cols),
            physicsClientId=c))
    n = len(chunks) - 1
    body = pb.createMultiBody(mass, col_ids[0], vis_ids[0], [float(v) for v in position], quat_rpy(yaw=yaw),
                              baseInertialFramePosition=[float(v) for v in com],
                              linkMasses=[0.0] * n, linkCollisionShapeIndices=col_ids[1:],
                              linkVisualShapeIndices=vis_ids[1:], linkPositions=[[0, 0, 0]] * n,
                              linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0, 0, 0]] * n,
                              linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
                              linkJointTypes=[pb.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
                              physicsClientId=c)
    links = [-1, *range(n)]
    for link in links:
        pb.changeDynamics(body, link, lateralFriction=friction, spinningFriction=0.002, rollingFriction=0.0001,
                          physicsClientId=c)
    obj = world.register(name, body, "compound", tuple(size) if size else (float(scale),), color, role=role,
                         links=links, semantic_color=semantic_color)
    obj.scale = float(scale)
    return obj


def ring_parts(inner_r: float, wall: float, half_h: float, z: float, n: int = 8) -> list[tuple]:
    """A polygonal ring of ``n`` wall boxes whose inner faces touch the circle of radius ``inner_r``, centred
    at height ``z`` (box parts for ``add_shapes``)."""
    rm = inner_r + wall / 2
    half_len = (inner_r + wall) * np.tan(np.pi / n) + 0.0005
    return [("box", (wall / 2, half_len, half_h), (rm * np.cos(a), rm * np.sin(a), z), (0.0, 0.0, a))
            for a in (2 * np.pi * k / n for k in range(n))]


def add_colour_pads(world: World, colours: list[str], spots, half: float, half_thick: float) -> list[str]:
    """Flat squares on the table, visual only (no collision), ``target_<colour>`` at the matching spot: receivers
    named by their colour. Returns their names."""
    names = []
    for colour, spot in zip(colours, spots):
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[half, half, half_thick],
                                   rgbaColor=rgba(COLORS[colour]), physicsClientId=world.c)
        body = pb.createMultiBody(0, -1, vis, [*spot, half_thick], physicsClientId=world.c)
        world.register(f"target_{colour}", body, "box", (half, half, half_thick), COLORS[colour], role="receiver",
                       semantic_color=True)
        names.append(f"target_{colour}")
    return names


def rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def tilt(quat) -> float:
    """Angle (rad) between a body's z axis and world z."""
    m = np.array(pb.getMatrixFromQuaternion(list(quat))).reshape(3, 3)
    return float(np.arccos(np.clip(m[2, 2], -1.0, 1.0)))


def touching(world: World, a: int, b: int) -> bool:
    return bool(pb.getContactPoints(bodyA=a, bodyB=b, physicsClientId=world.c))
