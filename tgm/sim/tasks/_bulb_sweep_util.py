"""Helpers of light_bulb_in and sweep_to_dustpan_of_size: rigid bodies from boxes, cylinders, capsules and
spheres with a full orientation per part (a pitched dustpan floor, a capsule bulb), and hollow rings (a socket,
a bulb holder) made of wall boxes around a circle."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import rgba
from tgm.sim.world import Obj, World

MAX_SHAPES = 16


def add_shapes(world: World, name: str, parts: list[tuple], position, color, mass: float = 0.1,
               yaw: float = 0.0, role: str | None = None, friction: float = 1.0, size: tuple = (),
               semantic_color: bool = False, colors: list | None = None, com=(0.0, 0.0, 0.0),
               scale: float = 1.0) -> Obj:
    """One rigid body (at most 16 shapes): parts = [(kind, dims, offset[, euler])] in metres, already scaled;
    kind "box" (half extents), "cyl" / "capsule" (radius, half length of the straight part), "sphere"
    (radius,). ``com``: the inertial frame's offset from the body origin. ``size`` is stored on the Obj."""
    if not 1 <= len(parts) <= MAX_SHAPES:
        raise ValueError(f"{name}: 1 to {MAX_SHAPES} shapes, got {len(parts)}")
    geom = {"box": pb.GEOM_BOX, "cyl": pb.GEOM_CYLINDER, "capsule": pb.GEOM_CAPSULE, "sphere": pb.GEOM_SPHERE}
    types, halves, radii, lengths, offs, orns, cols = [], [], [], [], [], [], []
    for i, part in enumerate(parts):
        kind, dims, off = part[0], part[1], part[2]
        euler = part[3] if len(part) > 3 else (0.0, 0.0, 0.0)
        types.append(geom[kind])
        halves.append(list(dims) if kind == "box" else [0.0, 0.0, 0.0])
        radii.append(float(dims[0]) if kind != "box" else 0.0)
        lengths.append(2.0 * float(dims[1]) if kind in ("cyl", "capsule") else 0.0)
        offs.append([float(o) for o in off])
        orns.append(list(pb.getQuaternionFromEuler(list(euler))))
        cols.append(rgba(colors[i] if colors is not None else color))
    c = world.c
    col = pb.createCollisionShapeArray(types, radii=radii, halfExtents=halves, lengths=lengths,
                                       collisionFramePositions=offs, collisionFrameOrientations=orns,
                                       physicsClientId=c)
    vis = pb.createVisualShapeArray(types, radii=radii, halfExtents=halves, lengths=lengths,
                                    visualFramePositions=offs, visualFrameOrientations=orns, rgbaColors=cols,
                                    physicsClientId=c)
    body = pb.createMultiBody(mass, col, vis, list(position), pb.getQuaternionFromEuler([0, 0, yaw]),
                              baseInertialFramePosition=list(com), physicsClientId=c)
    pb.changeDynamics(body, -1, lateralFriction=friction, spinningFriction=0.002, rollingFriction=0.0001,
                      physicsClientId=c)
    obj = world.register(name, body, "compound", tuple(size) if size else (scale,), color, role=role,
                         semantic_color=semantic_color)
    obj.scale = float(scale)
    return obj


def ring_parts(inner_r: float, wall: float, half_h: float, z: float, n: int = 8) -> list[tuple]:
    """A polygonal ring of ``n`` wall boxes whose inner faces touch the circle of radius ``inner_r``, centred
    at height ``z`` (box parts for ``add_shapes``)."""
    rm = inner_r + wall / 2
    half_len = (inner_r + wall) * np.tan(np.pi / n) + 0.0005
    return [("box", (wall / 2, half_len, half_h), (rm * np.cos(a), rm * np.sin(a), z), (0.0, 0.0, a))
            for a in (2 * np.pi * k / n for k in range(n))]


def tilt(quat) -> float:
    """Angle (rad) between a body's z axis and world z."""
    m = np.array(pb.getMatrixFromQuaternion(list(quat))).reshape(3, 3)
    return float(np.arccos(np.clip(m[2, 2], -1.0, 1.0)))


def rot2(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])
