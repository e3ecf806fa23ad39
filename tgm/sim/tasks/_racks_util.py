"""Helpers shared by the rack tasks (place_cups, empty_dishwasher): rigid bodies of boxes and cylinders with a
full orientation per part (tilted branches, plates on edge), and planar frame bookkeeping."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.sim.colors import rgba
from tgm.sim.world import Obj, World

MAX_SHAPES = 16


def quat_rpy(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> list[float]:
    return list(pb.getQuaternionFromEuler([roll, pitch, yaw]))


def add_shapes(world: World, name: str, parts: list[tuple], position, color, mass: float = 0.0,
               yaw: float = 0.0, role: str | None = None, friction: float = 1.0, size: tuple = (),
               scale: float = 1.0, colors: list | None = None, semantic_color: bool = False) -> Obj:
    """A rigid body of parts [("box", half_extents, offset, quat) | ("cyl", (radius, half_height), offset, quat)],
    all in metres (already scaled) and in the body frame, whose origin is ``position`` (for a dynamic body the
    origin is its centre of mass: put it where the mass is). Static bodies may have more than 16 parts (the
    extra chunks become fixed links, recoloured with the base through ``Obj.links``)."""
    types, halves, radii, lengths, offs, orns, cols = [], [], [], [], [], [], []
    for i, (kind, dims, off, quat) in enumerate(parts):
        offs.append([float(o) for o in off])
        orns.append([float(v) for v in quat])
        if kind == "box":
            types.append(pb.GEOM_BOX)
            halves.append([float(h) for h in dims])
            radii.append(0.0)
            lengths.append(0.0)
        elif kind == "cyl":
            types.append(pb.GEOM_CYLINDER)
            halves.append([0.0, 0.0, 0.0])
            radii.append(float(dims[0]))
            lengths.append(2.0 * float(dims[1]))
        else:
            raise ValueError(f"unknown part kind {kind!r}")
        cols.append(rgba(colors[i] if colors is not None else color))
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
    obj = world.register(name, body, "compound", tuple(size) if size else (scale,), color, role=role, links=links,
                         semantic_color=semantic_color)
    obj.scale = float(scale)
    return obj


def rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def touching(world: World, a: int, b: int) -> bool:
    return bool(pb.getContactPoints(bodyA=a, bodyB=b, physicsClientId=world.c))
