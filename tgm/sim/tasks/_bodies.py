"""Body and grasp helpers shared by a dozen tasks: multi-part bodies scaled by their role's size factor,
box-decomposition of a plate with holes, the transform bookkeeping of a held object (grasp offset -> gripper
target) and reserving a body's footprint in the layout."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.core.geometry import wrap_angle
from tgm.sim.tasks._shapes import add_shapes, rot2
from tgm.sim.world import Obj, World, yaw_of


def role_scale(world: World, role: str | None, scalable: bool = True) -> float:
    """The MO-SIZE / RO-SIZE scale World.add_* would apply to an object of ``role``."""
    if not scalable or world.perturbation is None:
        return 1.0
    return float(world.perturbation.scale_for(role))


def add_parts(world: World, name: str, parts: list[tuple], position, color, mass: float = 0.1, yaw: float = 0.0,
              role: str | None = None, friction: float = 1.0, scale: float = 1.0, size: tuple = (),
              semantic_color: bool = False, colors: list | None = None) -> Obj:
    """``add_shapes`` with parts ``("box", half_extents, offset[, yaw]) | ("cyl", (radius, half_height), offset)``
    in metres before ``scale``, which multiplies every dimension and offset (pass ``role_scale``)."""
    s = float(scale)
    scaled = [(p[0], [d * s for d in p[1]], [o * s for o in p[2]], p[3] if len(p) > 3 else 0.0) for p in parts]
    return add_shapes(world, name, scaled, position, color, mass=mass, yaw=yaw, role=role, friction=friction,
                      size=size, scale=s, colors=colors, semantic_color=semantic_color)


def plate_with_holes(outer_half: tuple[float, float], holes: list[list[tuple]]) -> list[tuple]:
    """Boxes (half_x, half_y, centre_x, centre_y) covering the rectangle [-hx, hx] x [-hy, hy] minus the holes.
    Each hole is a union of axis-aligned rectangles (cx, cy, half_x, half_y). Grid decomposition on the
    rectangles' edges, with cells merged along x into strips to keep the part count low."""
    hx, hy = outer_half
    rects = [r for h in holes for r in h]
    xs = sorted({-hx, hx, *[min(max(r[0] + sx * r[2], -hx), hx) for r in rects for sx in (-1, 1)]})
    ys = sorted({-hy, hy, *[min(max(r[1] + sy * r[3], -hy), hy) for r in rects for sy in (-1, 1)]})

    def inside(x, y):
        return any(abs(x - r[0]) < r[2] and abs(y - r[1]) < r[3] for r in rects)

    out = []
    for j in range(len(ys) - 1):
        y0, y1 = ys[j], ys[j + 1]
        if y1 - y0 < 1e-6:
            continue
        run = None
        for i in range(len(xs) - 1):
            x0, x1 = xs[i], xs[i + 1]
            if x1 - x0 < 1e-6:
                continue
            solid = not inside((x0 + x1) / 2, (y0 + y1) / 2)
            if solid:
                run = (run[0], x1) if run else (x0, x1)
            elif run:
                out.append(run + (y0, y1))
                run = None
        if run:
            out.append(run + (y0, y1))
    return [((b - a) / 2, (d - c) / 2, (a + b) / 2, (c + d) / 2) for a, b, c, d in out]


def fold_gripper_yaw(yaw: float) -> float:
    """The parallel gripper is symmetric under a half turn: fold a yaw into [-pi/2, pi/2)."""
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


def held_offset(world: World, name: str) -> dict:
    """Where the held object sits relative to the grasp frame (in the gripper's yaw frame)."""
    gp, gq = world.robot.grasp_pose()
    op, oq = world.pose(name)
    # the grasp frame points down (Euler (pi, 0, yaw)); its world yaw about +z is -euler_z. Work with the
    # heading of the frame's x axis, which is what matters for planar bookkeeping.
    gyaw = gripper_heading(gq)
    d = rot2(-gyaw) @ (op[:2] - gp[:2])
    return {"dxy": d, "dz": float(op[2] - gp[2]), "dyaw": wrap_angle(yaw_of(oq) - gyaw), "gyaw": gyaw}


def gripper_heading(quat) -> float:
    m = np.array(pb.getMatrixFromQuaternion(list(quat))).reshape(3, 3)
    return float(np.arctan2(m[1, 0], m[0, 0]))


def gripper_target(offset: dict, obj_xy, obj_z: float, obj_yaw_options) -> tuple[np.ndarray, float]:
    """Grasp-frame position and ``act`` yaw that bring the held object to (obj_xy, obj_z) with a yaw from
    ``obj_yaw_options`` (symmetric equivalents): the one whose wrist heading is nearest neutral is used."""
    best = None
    for oy in obj_yaw_options:
        heading = wrap_angle(oy - offset["dyaw"])
        # the wrist reaches headings near the neutral one (act yaw 0) best; then prefer small rotations
        cost = abs(heading) + 0.5 * abs(wrap_angle(heading - offset["gyaw"]))
        if best is None or cost < best[0]:
            best = (cost, heading)
    heading = best[1]
    xy = np.asarray(obj_xy, float) - rot2(heading) @ offset["dxy"]
    z = obj_z - offset["dz"]
    return np.array([xy[0], xy[1], z]), heading_to_act_yaw(heading)


def heading_to_act_yaw(heading: float) -> float:
    """Task.act(yaw) builds Euler (pi, 0, yaw); return the yaw whose grasp frame x axis has this heading."""
    from tgm.core.geometry import down_quat

    h0 = gripper_heading(down_quat(0.0))
    h1 = gripper_heading(down_quat(0.5))
    sign = 1.0 if abs(wrap_angle(h1 - h0 - 0.5)) < 1e-6 else -1.0
    return wrap_angle(sign * (heading - h0))


def reserve_footprint(world: World, obj: Obj, spacing: float = 0.08) -> None:
    """Keep COLOSSEUM's distractors off a large body. tgm.sim.perturb places distractors at least 0.12 m from
    every registered object's *origin*, which leaves the far parts of a big body (a sorter, a peg base, a grill)
    open to a distractor dropped onto or into it. This registers shapeless, invisible marker bodies (role
    ``static``: never grasped, never recoloured) on a grid over the body's footprint so the sampler avoids it."""
    links = obj.links
    lo = np.min([pb.getAABB(obj.body, link, physicsClientId=world.c)[0] for link in links], axis=0)
    hi = np.max([pb.getAABB(obj.body, link, physicsClientId=world.c)[1] for link in links], axis=0)
    nx = max(2, int(np.ceil((hi[0] - lo[0]) / spacing)) + 1)
    ny = max(2, int(np.ceil((hi[1] - lo[1]) / spacing)) + 1)
    reserve_points(world, f"{obj.name}_footprint",
                   [(x, y) for x in np.linspace(lo[0], hi[0], nx) for y in np.linspace(lo[1], hi[1], ny)])


def reserve_points(world: World, prefix: str, points) -> None:
    """Register shapeless, invisible marker bodies (role ``static``) at the table points ``points`` [(x, y)]:
    tgm.sim.perturb keeps its distractors clear of every registered body's box (by 0.06 m), so a grid of
    markers spaced under 0.12 m keeps distractors off the area it covers (e.g. the path an expert sweeps)."""
    for k, (x, y) in enumerate(points):
        body = pb.createMultiBody(0.0, -1, -1, [float(x), float(y), 0.0], physicsClientId=world.c)
        world.register(f"{prefix}_{k}", body, "marker", (0.0,), (0.0, 0.0, 0.0), role="static")
