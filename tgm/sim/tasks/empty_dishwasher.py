"""empty_dishwasher: take the named plate out of the dish rack, past its neighbours, and put it on the mat.

The dish rack (static) is a base plate with two low rails along its length, on which three plates (cylinders
standing on edge) rest, each held upright between two pairs of tines, inside a basket (a wire round its top
edge on corner posts, its end wires as far from the end plates as the open fingers need, its side wires outside
the plates' rims); the plates stand face to face in slots along the rack's axis, which points away from the
robot. The mat (a thin square, the receiver area) lies on the table in front of the rack (towards the robot),
so a plate leaves over the rack's front end and its neighbours. The expert grasps the named plate by its top
edge (the gripper pointing down, the fingers closing across the plate), lifts it straight up until its bottom
edge clears the neighbours' tops (the via-point keyframe of TGM-VLA Sec. III-A: the planner's ordinary lifted
approach only rises 6 cm, which drags the plate through its neighbour), carries it over the mat, sets it down
on its edge and lets go (it may stay up or fall flat), then retreats.

Variations: which plate (front = nearest the robot, middle, back). Success (RLBench's condition, a plate out of
the dishwasher): the named plate touches neither the rack nor the gripper, rests on the mat (its centre over
the mat, its centre no higher than a standing plate's) and nothing is grasped.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.core.geometry import down_quat
from tgm.sim.colors import COLOR_NAMES, COLORS, rgba
from tgm.sim.tasks._bodies import (
    fold_gripper_yaw,
    reserve_footprint,
    role_scale,
)
from tgm.sim.tasks._shapes import add_shapes, quat_rpy, rot2, touching
from tgm.sim.tasks.base import Task

PLATE_R = 0.05
PLATE_HT = 0.005          # half thickness
PLATE_MASS = 0.08
PLATE_FRICTION = 0.9
N_SLOTS = 3
SLOT_CLEAR = 0.072        # plate centre to the neighbour's near face: the open fingers need 6.5 cm
BASE_HALF_Y = 0.06
BASE_HT = 0.004
RAIL_Y = 0.024            # rails' centre lines across the rack
RAIL_HALF = (0.004, 0.006)  # half width, half height
TINE_Y = 0.032
TINE_HALF = (0.002, 0.003)
TINE_RISE = 0.45         # tines' tops above the plates' centres, in plate radii
SIDE_RISE = 0.55         # the basket's side wires' tops above the plates' centres, in plate radii
SIDE_WIRE = (0.002, 0.004)  # half width, half height
TINE_GAP = 0.0025         # plate face to tine
END_CLEAR = 0.062         # an end plate's centre to the basket's end wire (the open finger's outer face is 5 cm out)
RIM_CLEAR = 0.006         # a plate's rim to the basket's side wire
RACK_COLOR = (0.78, 0.8, 0.82)
MAT_HALF = 0.09
MAT_HT = 0.002
MAT_COLOR = (0.2, 0.45, 0.6)
GRASP_DEPTH = 0.012       # grasp point below the plate's top edge
CLEAR_MARGIN = 0.015      # the lifted plate's bottom edge above the neighbours' tops
SLOT_NAMES = ("front", "middle", "back")
SLOT_PHRASES = {"front": "nearest to you", "middle": "in the middle", "back": "furthest from you"}


def _place_rack_and_mat(world, rng, half_len: float, mat_half: float, set_down_z: float):
    """(rack yaw, rack centre, mat centre): the mat in front of the rack (towards the robot), so every plate
    leaves over the rack's front end, and the back ones over their neighbours; resampled until the set-down
    pose above the mat and 8 cm over it are reachable."""
    for _ in range(500):
        ryaw = rng.uniform(-0.3, 0.3)
        rc = np.array([rng.uniform(0.1, 0.18), rng.uniform(-0.12, 0.12)])
        ahead = half_len + mat_half * np.sqrt(2) + 0.01
        mc = rc + rot2(ryaw) @ np.array([-ahead, rng.uniform(-0.05, 0.05)])
        down = down_quat(fold_gripper_yaw(ryaw + np.pi / 2))
        if (mc[0] >= -0.2 and abs(mc[1]) <= 0.25
                and world.reachable((mc[0], mc[1], set_down_z), down)
                and world.reachable((mc[0], mc[1], set_down_z + 0.08), down)):
            return ryaw, rc, mc
    raise RuntimeError("could not place the rack and the mat")


def _add_plates(world, rng, slot_x, rc, ryaw: float, r: float, ht: float, zc: float, ms: float) -> list:
    """One plate per slot, standing in the rack (axis along the rack's), each of a different colour."""
    names = list(COLOR_NAMES)
    picks = rng.choice(len(names), size=N_SLOTS, replace=False)
    c = world.c
    plates = []
    q = quat_rpy(0.0, np.pi / 2, ryaw)    # the cylinder's axis along the rack's axis
    for k, x in enumerate(slot_x):
        xy = rc + rot2(ryaw) @ np.array([x, 0.0])
        color = COLORS[names[picks[k]]]
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=2 * ht, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=2 * ht, rgbaColor=rgba(color),
                                   physicsClientId=c)
        body = pb.createMultiBody(PLATE_MASS, col, vis, [xy[0], xy[1], zc], q, physicsClientId=c)
        pb.changeDynamics(body, -1, lateralFriction=PLATE_FRICTION, spinningFriction=0.002,
                          rollingFriction=0.0001, physicsClientId=c)
        obj = world.register(f"plate_{SLOT_NAMES[k]}", body, "cylinder", (r, ht), color, role="manipulated")
        obj.scale = ms
        plates.append(obj)
    return plates


class EmptyDishwasher(Task):
    name = "empty_dishwasher"
    n_variations = N_SLOTS

    def instructions(self, variation: int) -> list[str]:
        s = SLOT_NAMES[variation]
        return [f"take the {s} plate out of the dish rack", f"empty the dishwasher: take out the {s} plate",
                f"remove the {s} plate from the dish rack and put it on the mat",
                f"lift the plate {SLOT_PHRASES[s]} out of the rack and set it down on the mat",
                f"unload the {s} plate from the dishwasher rack"]

    # --- scene ---------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        self.slot = int(variation)
        rs, ms = role_scale(world, "receiver"), role_scale(world, "manipulated")
        r, ht = PLATE_R * ms, PLATE_HT * ms
        pitch = max(SLOT_CLEAR + ht, (SLOT_CLEAR + PLATE_HT) * rs)
        # the basket's end wires as far from the end plates as the open fingers need (a small plate is grasped
        # low, beside them), and its side wires outside the largest plate's rim (else MO-SIZE's large plates,
        # or RO-SIZE's small racks, trap the plate under them)
        half_len = (N_SLOTS - 1) * pitch / 2 + END_CLEAR + 2 * SIDE_WIRE[0]
        half_w = max(BASE_HALF_Y * rs, r + SIDE_WIRE[0] + RIM_CLEAR)
        mat_half = MAT_HALF * rs
        # the set-down point above the mat's centre (the grasp height over the plate's bottom edge)
        set_down_z = 2 * MAT_HT * rs + 0.005 + 2 * r - GRASP_DEPTH * ms
        ryaw, rc, mc = _place_rack_and_mat(world, rng, half_len, mat_half, set_down_z)
        self.rack_yaw = float(ryaw)
        rail_top = 2 * BASE_HT * rs + 2 * RAIL_HALF[1] * rs
        parts = [("box", (half_len, half_w, BASE_HT * rs), (0, 0, BASE_HT * rs), [0, 0, 0, 1])]
        for sy in (-1, 1):
            parts.append(("box", (half_len, RAIL_HALF[0] * rs, RAIL_HALF[1] * rs),
                          (0, sy * RAIL_Y * rs, 2 * BASE_HT * rs + RAIL_HALF[1] * rs), [0, 0, 0, 1]))
        self.slot_x = [(k - (N_SLOTS - 1) / 2) * pitch for k in range(N_SLOTS)]
        # the plates rest on the rails: centre height where the rim meets the rails' inner top edges
        a = (RAIL_Y - RAIL_HALF[0]) * rs
        zc = rail_top + np.sqrt(max(r * r - a * a, 1e-6)) + 0.0005
        # tines up to 0.45 r above the plates' centres, across them well inside their rims (the fingers pass
        # between them): a plate moved sideways before it is lifted clear catches on them
        tine_top = zc + TINE_RISE * r
        tine_hh = (tine_top - 2 * BASE_HT * rs) / 2
        tine_y = min(TINE_Y * rs, 0.6 * r)
        for x in self.slot_x:
            for sx in (-1, 1):
                for sy in (-1, 1):
                    parts.append(("box", (TINE_HALF[0], TINE_HALF[1], tine_hh),
                                  (x + sx * (ht + TINE_GAP + TINE_HALF[0]), sy * tine_y,
                                   2 * BASE_HT * rs + tine_hh), [0, 0, 0, 1]))
        # the basket: a wire round its top edge on corner posts, 0.55 r above the plates' centres, which a plate
        # carried out at the planner's usual 6 cm lift runs into (and the back plates into their neighbours)
        side_top = zc + SIDE_RISE * r
        wire_y = half_w - SIDE_WIRE[0]
        for sy in (-1, 1):
            parts.append(("box", (half_len, SIDE_WIRE[0], SIDE_WIRE[1]), (0, sy * wire_y, side_top - SIDE_WIRE[1]),
                          [0, 0, 0, 1]))
            parts.append(("box", (SIDE_WIRE[0], wire_y, SIDE_WIRE[1]),
                          (sy * (half_len - SIDE_WIRE[0]), 0, side_top - SIDE_WIRE[1]), [0, 0, 0, 1]))
            for sx in (-1, 1):
                post_hh = (side_top - 2 * BASE_HT * rs) / 2
                parts.append(("box", (SIDE_WIRE[0], SIDE_WIRE[0], post_hh),
                              (sx * (half_len - SIDE_WIRE[0]), sy * wire_y, 2 * BASE_HT * rs + post_hh), [0, 0, 0, 1]))
        self.rack = add_shapes(world, "dish_rack", parts, (rc[0], rc[1], 0.0), RACK_COLOR, mass=0.0, yaw=ryaw,
                               role="receiver", scale=rs, size=(half_len, half_w, max(tine_top, side_top)))
        reserve_footprint(world, self.rack)
        self.mat = world.add_box("mat", (MAT_HALF, MAT_HALF, MAT_HT), (mc[0], mc[1], MAT_HT), MAT_COLOR,
                                 mass=0.0, orientation=quat_rpy(yaw=rng.uniform(-0.4, 0.4)), role="receiver")
        self.plates = _add_plates(world, rng, self.slot_x, rc, ryaw, r, ht, zc, ms)
        self.target = self.plates[self.slot]
        self.targets = [self.target.name]   # holding another plate is a wrong-object choice

    # --- expert --------------------------------------------------------------------------------------------
    def expert(self, world):
        plate = self.target
        r = plate.size[0]
        p, _ = world.pose(plate.name)
        top = p[2] + r
        # the fingers close along the gripper's y axis: across the plate (along the rack's axis)
        yaw = fold_gripper_yaw(self.rack_yaw + np.pi / 2)
        grasp = np.array([p[0], p[1], top - GRASP_DEPTH * plate.scale])
        yield self.act(grasp, yaw, open_=False)
        # via point: straight up until the bottom edge clears every neighbour's top edge
        tops = [world.pose(o.name)[0][2] + o.size[0] for o in self.plates]
        g, _ = world.robot.grasp_pose()
        pz = world.pose(plate.name)[0][2]
        bottom_below_grasp = g[2] - (pz - r)
        clear = max(max(tops), self.rack.size[2]) + CLEAR_MARGIN + bottom_below_grasp
        yield self.act((g[0], g[1], clear), yaw, open_=False, ignore_collisions=True)
        g, _ = world.robot.grasp_pose()
        pp, _ = world.pose(plate.name)
        mp, _ = world.pose(self.mat.name)
        mat_top = mp[2] + self.mat.size[2]
        # set the plate down on its edge at the mat's centre, 5 mm above it
        target = np.array([mp[0] + g[0] - pp[0], mp[1] + g[1] - pp[1], mat_top + 0.005 + (g[2] - (pp[2] - r))])
        yield self.act(target, yaw, open_=True)
        yield self.act((target[0], target[1], target[2] + 0.08), yaw, open_=True)

    def success(self, world):
        plate = self.target
        p, _ = world.pose(plate.name)
        mp, mq = world.pose(self.mat.name)
        mat_yaw = pb.getEulerFromQuaternion(list(mq))[2]
        local = rot2(mat_yaw).T @ (p[:2] - mp[:2])
        half = self.mat.size[0]
        on_mat = bool(np.all(np.abs(local) < half) and p[2] < mp[2] + self.mat.size[2] + plate.size[0] + 0.01)
        resting = touching(world, plate.body, self.mat.body) or touching(world, plate.body, world.table)
        out = not touching(world, plate.body, self.rack.body) and not touching(world, plate.body, world.robot.id)
        return bool(on_mat and resting and out and not world.grasped_objects())
