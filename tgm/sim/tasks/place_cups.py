"""place_cups: hang 1, 2 or 3 of the three cups by their handles on the branches of the mug tree (cup holder).

A cup is one rigid low-poly body: ten wall boxes around a circle, a base plate and a handle loop (two radial
bars and an outer upright) whose hole faces sideways, along the tangent. The mug tree (static) is a base disc,
a pole and three cylindrical branches at three heights, 120 degrees apart, each rising 12 degrees from the
horizontal. The expert grasps a cup by the rim of a side wall (a quarter turn from its handle; the gripper pointing
down, the fingers closing across the wall), carries it high above a point just beyond the branch's tip with the handle's
hole on the branch's line, lowers it there, threads the handle onto the branch along the branch's axis (a
straight motion, collisions ignored), lets go (the cup swings and hangs from its handle) and lifts the gripper
straight up clear of the tree: five keyframes per cup (the cup's pose in the fingers measured again above the
branch: it may turn on the way). A layout is resampled unless every cup the expert takes has a grasp and a placement
in reach with the hand (boxes) clear of the tree, and the arm's links (their collision meshes, against the tree's
shapes; the hand's too at the branch) clear of it along the expert's motions, the arm's configuration carried from
one cup to the next.

Variations: how many cups to hang (1, 2, 3; RLBench's place_cups). Success: at least that many cups hang on the
tree (touching it, touching neither the table nor the gripper) and nothing is grasped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from tgm.core.geometry import down_quat, euler_to_quat, quat_to_euler, wrap_angle
from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks._bodies import (
    fold_gripper_yaw,
    gripper_heading,
    heading_to_act_yaw,
    reserve_footprint,
    role_scale,
)
from tgm.sim.tasks._shapes import add_shapes, quat_rpy, touching, unit
from tgm.sim.robot import ARM_JOINTS, ROBOT_BASE
from tgm.sim.tasks.base import Task
from tgm.sim.world import yaw_of

# the cup (nominal, before MO-SIZE)
CUP_R = 0.041             # wall centre-line radius (the open inner finger must clear the far wall)
WALL_T = 0.005
CUP_H = 0.08
BASE_T = 0.005
N_WALLS = 10
COM_Z = 0.4 * CUP_H       # the body's origin (its centre of mass) above the cup's bottom
HANDLE_L = 0.03           # radial length of the handle's bars, from the wall's outer face
HANDLE_HW = 0.005         # tangential half width of the handle's parts
HANDLE_HB = 0.004         # half thickness of the bars
HANDLE_TOP = 0.068        # bars' centre heights above the bottom
HANDLE_BOT = 0.02
CUP_MASS = 0.06
CUP_FRICTION = 0.8
GRASP_DEPTH = 0.012       # grasp point below the rim
N_CUPS = 3
# the tree (nominal, before RO-SIZE)
TREE_BASE = (0.06, 0.006)     # radius, half height
POLE_R = 0.011
BRANCH_R = 0.006
BRANCH_L = 0.13
BRANCH_TILT = np.deg2rad(12.0)
BRANCH_Z = (0.14, 0.18, 0.22)
TREE_COLOR = (0.55, 0.38, 0.22)
HANG_CLEAR = 0.005        # a hanging cup's lowest point above the table (below the root: the tilt adds 1 cm)
PRE_THREAD = 0.025        # the handle's hole this far beyond the branch's tip before threading
# the Panda hand and fingers as boxes in the grasp frame: (half along the closing axis, half across it, z range)
HAND_BOXES = ((0.106, 0.037, (0.034, 0.3)), (0.072, 0.016, (-0.012, 0.034)))
HAND_HALF_D = HAND_BOXES[0][1]
HAND_MARGIN = 0.005
# the arm's links (Panda links 1 to 7, their collision meshes) keep this from the tree along the expert's paths
ARM_MARGIN = 0.01
ARM_PATH_STEP = 0.04      # the expert's paths checked in steps of at most this many metres
ARM_PATH_TURN = 0.25      # and radians
# the hand (its collision mesh) keeps this from the tree at the branch: the hand tilts to set upright a cup tipped
# in the fingers, by up to about 10 degrees
HAND_PLACE_MARGIN = 0.015
PLACE_REACH_TOL = 0.005   # the placement poses planned within this IK error (the executed ones within 1 cm)
NUMBER_WORDS = ("one", "two", "three")


def handle_hole(scale: float) -> tuple[float, float]:
    """The handle hole's centre in the cup's frame: radial distance from the axis, height above the bottom."""
    inner = CUP_R + WALL_T / 2
    return (inner + (HANDLE_L - 2 * HANDLE_HB) / 2) * scale, (HANDLE_TOP + HANDLE_BOT) / 2 * scale


def cup_parts(s: float) -> list[tuple]:
    r, t, h, bt = CUP_R * s, WALL_T * s, CUP_H * s, BASE_T * s
    z0 = COM_Z * s
    lift = 0.001 * s
    seg_half = (r + t / 2) * np.tan(np.pi / N_WALLS) + 0.0005 * s
    parts = []
    for k in range(N_WALLS):
        th = 2 * np.pi * (k + 0.5) / N_WALLS      # no wall straight behind the handle's root
        # the walls stop 1 mm above the bottom: the cup stands on its base plate (4 contacts instead of 40)
        parts.append(("box", (t / 2, seg_half, (h - lift) / 2), (r * np.cos(th), r * np.sin(th), (h + lift) / 2 - z0),
                      quat_rpy(yaw=th)))
    b = (r - t / 2) / np.sqrt(2)
    parts.append(("box", (b, b, bt / 2), (0, 0, bt / 2 - z0), [0, 0, 0, 1]))
    inner = (CUP_R + WALL_T / 2) * s
    hl, hw, hb = HANDLE_L * s, HANDLE_HW * s, HANDLE_HB * s
    for zc in (HANDLE_TOP * s, HANDLE_BOT * s):
        parts.append(("box", (hl / 2, hw, hb), (inner + hl / 2 - 0.001 * s, 0, zc - z0), [0, 0, 0, 1]))
    up_half = (HANDLE_TOP - HANDLE_BOT) / 2 * s + hb
    parts.append(("box", (hb, hw, up_half), (inner + hl - hb, 0, (HANDLE_TOP + HANDLE_BOT) / 2 * s - z0),
                  [0, 0, 0, 1]))
    return parts


@dataclass(frozen=True)
class GraspOption:
    """One way to take a cup and hang it: its cost, the grasp position ``g``, the wrist yaw at the pick and the
    hand's side of the branch (``sign``), whether the hand clears the tree there, and the wall's and the wrist's
    yaw at the branch."""
    cost: float
    g: np.ndarray
    psi_pick: float
    sign: int
    clear: bool
    th_place: float
    psi_place: float

    @property
    def chosen(self) -> tuple:
        """(cost, grasp position, act yaw, sign): what the planner returns of an option."""
        return self.cost, self.g, self.psi_pick, self.sign


class PlaceCups(Task):
    name = "place_cups"
    n_variations = N_CUPS

    def instructions(self, variation: int) -> list[str]:
        n = variation + 1
        w = NUMBER_WORDS[variation]
        cups, mugs = ("cup", "mug") if n == 1 else ("cups", "mugs")
        them = "it" if n == 1 else "them"
        return [f"place {n} {cups} on the cup holder", f"hang {w} {cups} on the mug tree",
                f"put {w} of the {mugs} onto the branches of the mug tree",
                f"pick up {w} {cups} and hang {them} on the cup holder by the handle",
                f"place {w} {mugs} onto the pegs of the cup holder"]

    # --- scene ---------------------------------------------------------------------------------------------
    def build(self, world, rng, variation):
        self.n_target = int(variation) + 1
        rs, ms = role_scale(world, "receiver"), role_scale(world, "manipulated")
        self.ms, self.rs = ms, rs
        rho, zh = handle_hole(ms)
        cup_z0 = COM_Z * ms
        reach = 0.6 * BRANCH_L * rs + (CUP_R + WALL_T) * ms + 0.04
        spacing = 2 * (CUP_R + WALL_T + HANDLE_L) * ms + 0.03
        for _ in range(500):
            tc = np.array([rng.uniform(0.06, 0.14), rng.uniform(-0.1, 0.1)])
            tyaw = rng.uniform(-np.pi, np.pi)
            branches = self._branches(tc, tyaw, rs, ms)
            if not all(self._branch_reachable(world, b, rho, zh, cup_z0) for b in branches):
                continue
            # the cups stand on the table clear of the tree's base and of each other, handles pointing anywhere
            # (the expert picks a wall whose grasp keeps the hand clear of the branches)
            spots = []
            for _ in range(400):
                p = np.array([rng.uniform(-0.12, 0.25), rng.uniform(-0.27, 0.27)])
                if np.linalg.norm(p - tc) >= reach and all(np.linalg.norm(p - q) >= spacing for q in spots):
                    spots.append(p)
                    if len(spots) == N_CUPS:
                        break
            if len(spots) < N_CUPS:
                continue
            cyaws = [rng.uniform(-np.pi, np.pi) for _ in spots]
            # resample a layout where a cup the expert takes has no grasp and placement that keeps the arm and
            # the hand clear of the tree (the forearm sweeps over the branches to a cup behind or beside it)
            self.branches = branches
            self.tree_top = max(b["root"][2] for b in branches) + 0.02 * rs
            # the arm's clearance is checked against the tree's collision shapes: a probe body (collision only)
            # stands in for the tree while the layout is checked
            probe = self._probe_tree(world, tc)
            try:
                feasible = self._layout_feasible(world, spots, cyaws, rho, zh, cup_z0, probe)
            finally:
                pb.removeBody(probe, physicsClientId=world.c)
            if feasible:
                break
        else:
            raise RuntimeError("could not place a mug tree with every branch in reach and the cups around it")
        parts = self._tree_parts(tc)
        self.tree = add_shapes(world, "mug_tree", parts, (tc[0], tc[1], 0.0), TREE_COLOR, mass=0.0, role="receiver",
                               scale=rs, size=(TREE_BASE[0] * rs, self.tree_top))
        reserve_footprint(world, self.tree)
        names = list(COLOR_NAMES)
        picks = rng.choice(len(names), size=N_CUPS, replace=False)
        self.cups = []
        for k, (p, cyaw) in enumerate(zip(spots, cyaws)):
            cup = add_shapes(world, f"cup_{k}", cup_parts(ms), (p[0], p[1], cup_z0), COLORS[names[picks[k]]],
                             mass=CUP_MASS, yaw=cyaw, role="manipulated", friction=CUP_FRICTION, scale=ms,
                             size=(CUP_R * ms, WALL_T * ms, CUP_H * ms))
            self.cups.append(cup)

    def _tree_parts(self, tc) -> list[tuple]:
        rs = self.rs
        parts = [("cyl", (TREE_BASE[0] * rs, TREE_BASE[1] * rs), (0, 0, TREE_BASE[1] * rs), [0, 0, 0, 1])]
        pole_hh = self.tree_top / 2
        parts.append(("cyl", (POLE_R * rs, pole_hh), (0, 0, pole_hh), [0, 0, 0, 1]))
        for b in self.branches:
            centre = b["root"] + b["axis"] * b["length"] / 2
            parts.append(("cyl", (BRANCH_R * rs, b["length"] / 2), (centre[0] - tc[0], centre[1] - tc[1], centre[2]),
                          quat_rpy(0.0, np.pi / 2 - BRANCH_TILT, b["yaw"])))
        return parts

    def _probe_tree(self, world, tc) -> int:
        """A static collision-only body with the tree's shapes at ``tc`` (for the layout's arm clearance check)."""
        parts = self._tree_parts(tc)
        types = [pb.GEOM_CYLINDER if k == "cyl" else pb.GEOM_BOX for k, _, _, _ in parts]
        col = pb.createCollisionShapeArray(
            types, radii=[float(d[0]) for _, d, _, _ in parts], halfExtents=[[0.0, 0.0, 0.0]] * len(parts),
            lengths=[2.0 * float(d[1]) for _, d, _, _ in parts],
            collisionFramePositions=[[float(v) for v in o] for _, _, o, _ in parts],
            collisionFrameOrientations=[[float(v) for v in q] for _, _, _, q in parts], physicsClientId=world.c)
        return pb.createMultiBody(0.0, col, -1, [float(tc[0]), float(tc[1]), 0.0], physicsClientId=world.c)

    def _branches(self, tc, tyaw, rs, ms) -> list[dict]:
        out = []
        # a cup hanging from the lowest branch (slid down to the pole, tilted about its handle) clears the table:
        # RO-SIZE's small trees keep their lowest branch at least that high
        rho, zh = handle_hole(ms)
        hang = np.hypot(rho + (CUP_R + WALL_T / 2) * ms, zh) + HANG_CLEAR
        z_low = max(BRANCH_Z[0] * rs, hang)
        for k, z in enumerate(BRANCH_Z):
            yaw = tyaw + 2 * np.pi * k / 3
            d = unit(yaw)
            axis = np.array([d[0] * np.cos(BRANCH_TILT), d[1] * np.cos(BRANCH_TILT), np.sin(BRANCH_TILT)])
            length = BRANCH_L * rs
            # the cup's centre (its handle's hole) this far from the pole: the cup clear of the pole, and the
            # hand (above the cup, across the branch) clear of the pole too
            t_fin = max(HAND_HALF_D + POLE_R * rs + 0.012, (CUP_R + WALL_T / 2) * ms + POLE_R * rs + 0.008)
            rho, _ = handle_hole(ms)
            if rho < HAND_HALF_D + POLE_R * rs + HAND_MARGIN + 0.002:
                # a small cup's handle holds the hand (grasping a side wall, its long side along the branch)
                # too near the pole's line: hang it so far out that the hand's end passes the pole
                t_fin = max(t_fin, HAND_BOXES[0][0] + POLE_R * rs + HAND_MARGIN + 0.005 - CUP_R * ms)
            t_fin = min(t_fin, length * np.cos(BRANCH_TILT) - 0.015)
            out.append({"yaw": yaw, "d": d, "axis": axis, "length": length,
                        "root": np.array([tc[0], tc[1], z_low + (z - BRANCH_Z[0]) * rs]),
                        "s_fin": t_fin / np.cos(BRANCH_TILT), "s_pre": length + PRE_THREAD})
        return out

    def _hole_poses(self, b, s_along, sign, rho, zh, z0):
        """The cup's centre and yaw with its handle's hole at distance ``s_along`` on branch ``b``'s axis; the
        handle points to the branch's ``sign`` side (+1: left of the branch's direction)."""
        hole = b["root"] + b["axis"] * s_along
        h_yaw = b["yaw"] + sign * np.pi / 2
        centre = np.array([*(hole[:2] - unit(h_yaw) * rho), hole[2] - zh + z0])
        return centre, h_yaw

    def _branch_reachable(self, world, b, rho, zh, z0) -> bool:
        for sign in (1, -1):
            ok = True
            for s_along in (b["s_pre"], b["s_fin"]):
                c, _ = self._hole_poses(b, s_along, sign, rho, zh, z0)
                # the grasp on the side wall away from the pole, closing radially (along the branch)
                g = c[:2] + b["d"] * CUP_R * self.ms
                gz = c[2] - z0 + CUP_H * self.ms - GRASP_DEPTH * self.ms
                if not world.reachable((g[0], g[1], gz), down_quat(fold_gripper_yaw(b["yaw"] - np.pi / 2))):
                    ok = False
                    break
            if ok:
                return True
        return False

    # --- expert --------------------------------------------------------------------------------------------
    def _tree_points(self) -> list[tuple[np.ndarray, float]]:
        """Points along the tree's pole and branches with their radii (for the hand's clearance checks)."""
        rs = self.rs
        pts = []
        tc = self.branches[0]["root"]
        for z in np.arange(TREE_BASE[1] * rs, self.tree_top + 1e-9, 0.01):
            pts.append((np.array([tc[0], tc[1], z]), POLE_R * rs))
        for b in self.branches:
            for s_along in np.arange(0.0, b["length"] + 1e-9, 0.01):
                pts.append((b["root"] + b["axis"] * s_along, BRANCH_R * rs))
        return pts

    def _hand_clear(self, grasp, closing_yaw, points) -> bool:
        """Whether the hand and fingers (boxes around the grasp point, closing axis at ``closing_yaw``) keep
        HAND_MARGIN from every point (with its radius)."""
        u, v = unit(closing_yaw), unit(closing_yaw + np.pi / 2)
        for p, r in points:
            d = p[:2] - grasp[:2]
            a, c = abs(d @ u), abs(d @ v)
            dz = p[2] - grasp[2]
            for half_u, half_v, (z0, z1) in HAND_BOXES:
                m = r + HAND_MARGIN
                if a < half_u + m and c < half_v + m and z0 - m < dz < z1 + m:
                    return False
        return True

    def _plan_grasp(self, world, cup, b, rho, zh, z0):
        """Choose the wall to grasp (a side wall where possible) and the side of the branch the handle goes
        to: the grasp and the cup's poses at the branch in reach, the hand clear of the tree there, and the wrist
        turning least. Returns (grasp position, act yaw, sign)."""
        p, q = world.pose(cup.name)
        best, fallback, _ = self._grasp_options(world, p[:2], p[2] - COM_Z * cup.scale, yaw_of(q), cup.scale, b,
                                                rho, zh, z0, self.tree.body)
        _, g, psi, sign = best or fallback
        return g, psi, sign

    def _layout_feasible(self, world, spots, cyaws, rho, zh, z0, tree_body) -> bool:
        """Whether each cup the expert takes (the nearest the robot's base, onto the branches in the expert's
        order) has a grasp and placement with the arm and the hand clear of the tree. The arm's configuration
        is carried from one cup to the next as the expert's motions leave it (IK is local: where the arm comes
        from decides where its elbow goes)."""
        robot = world.robot
        base = np.array(ROBOT_BASE[:2])
        order = sorted(range(len(spots)), key=lambda k: np.linalg.norm(spots[k] - base))
        saved = [pb.getJointState(robot.id, j, physicsClientId=world.c)[:2] for j in ARM_JOINTS]
        try:
            for k, b in zip(order, self._assignments(world)[: self.n_target]):
                best, _, q_end = self._grasp_options(world, spots[k], 0.0, cyaws[k], self.ms, b, rho, zh, z0,
                                                     tree_body)
                if best is None:
                    return False
                for j, v in zip(ARM_JOINTS, q_end):
                    pb.resetJointState(robot.id, j, v, physicsClientId=world.c)
        finally:
            for j, (v, dv) in zip(ARM_JOINTS, saved):
                pb.resetJointState(robot.id, j, v, dv, physicsClientId=world.c)
        return True

    def _grasp_options(self, world, xy, bottom, alpha, s, b, rho, zh, z0, tree_body):
        """(best feasible option or None, cheapest option) as (cost, grasp position, act yaw, sign) for a cup
        standing at ``xy`` (bottom at height ``bottom``, handle at yaw ``alpha``) and branch ``b``."""
        p = np.asarray(xy, float)
        points = self._tree_points()
        current = heading_to_act_yaw(gripper_heading(world.robot.grasp_pose()[1]))
        options = []
        for j in range(N_WALLS):
            th_rel = 2 * np.pi * (j + 0.5) / N_WALLS
            if abs(wrap_angle(th_rel)) < 1.0:        # not next to the handle
                continue
            th = alpha + th_rel
            g = np.array([*(p[:2] + unit(th) * CUP_R * s), bottom + CUP_H * s - GRASP_DEPTH * s])
            clear = self._hand_clear(g, th, points)
            # the closing axis radial; either of the two symmetric wrist yaws (the one nearer the wrist's current
            # yaw turns the hand less on the way, and the yaw at the branch follows from it)
            for psi_pick, sign in [(wrap_angle(fold_gripper_yaw(th - np.pi / 2) + f), sg)
                                   for f in (0.0, np.pi) for sg in (1, -1)]:
                if abs(psi_pick) > 2.0:
                    continue
                h_yaw = b["yaw"] + sign * np.pi / 2
                turn = wrap_angle(h_yaw - alpha)
                psi_place = wrap_angle(psi_pick + turn)
                # prefer a side wall (the hanging cup swings across the branch, in the plane of that wall, so it
                # slides out between the open fingers; a finger inside a cup grasped opposite its handle is caught
                # by the handle's wall), on the side away from the pole
                pole_side = np.cos(th + turn - b["yaw"]) < 0
                cost = (abs(psi_place) + 0.3 * abs(psi_pick) + 1.5 * abs(abs(wrap_angle(th_rel)) - np.pi / 2)
                        + 0.5 * pole_side + 0.5 * abs(wrap_angle(psi_pick - current)))
                options.append(GraspOption(cost, g, psi_pick, sign, clear, th + turn, psi_place))
        # cheapest first; the IK-based checks only until one passes (the cheapest feasible option)
        options.sort(key=lambda o: o.cost)
        fallback = options[0].chosen if options else None
        for o in options:
            cost, g, psi_pick, sign, th_place, psi_place = o.cost, o.g, o.psi_pick, o.sign, o.th_place, o.psi_place
            if not (o.clear and abs(psi_place) < 2.2):
                continue
            if not world.reachable(g, down_quat(psi_pick)):
                continue
            ok = True
            gps = []
            for s_along in (b["s_pre"], b["s_fin"]):
                c, _ = self._hole_poses(b, s_along, sign, rho, zh, z0)
                gp = np.array([*(c[:2] + unit(th_place) * CUP_R * s), c[2] - z0 + CUP_H * s - GRASP_DEPTH * s])
                gps.append(gp)
                # in reach with some slack: the cup sits a few millimetres off its nominal pose in the fingers
                if not (self._hand_clear(gp, th_place, points)
                        and world.reachable(gp, down_quat(psi_place), tol_m=PLACE_REACH_TOL)):
                    ok = False
                    break
            if not ok:
                continue
            # the arm along the expert's motions: to the grasp (lifted approach), up and across to above the
            # pre-threading pose (as high as in reach), down to it, along the branch, straight up after the release
            qg, qp = down_quat(psi_pick), down_quat(psi_place)
            top = gps[0][2] + 0.03
            for high_z in np.linspace(self.tree_top + 0.03 + (CUP_H - GRASP_DEPTH) * s, gps[0][2] + 0.03, 6):
                if world.reachable((*gps[0][:2], high_z), qp):
                    top = high_z
                    break
            up = np.array([*gps[1][:2], max(gps[1][2] + 0.05, self.tree_top + 0.04)])
            moves = [(g, qg, False, False), (np.array([*gps[0][:2], top]), qp, False, False),
                     (gps[0], qp, False, True), (gps[1], qp, True, True), (up, qp, True, True)]
            ok, q_end = world.arm_clear(moves, tree_body, ARM_MARGIN, HAND_PLACE_MARGIN, ARM_PATH_STEP,
                                        ARM_PATH_TURN)
            if ok:
                return (cost, g, psi_pick, sign), fallback, q_end
        return None, fallback, None

    def _assignments(self, world):
        """Which branches get cups, in order: those whose tip is nearest the robot's base first."""
        base = np.array(ROBOT_BASE[:2])
        return sorted(self.branches, key=lambda b: np.linalg.norm(b["root"][:2] + b["d"] * b["length"] - base))

    @staticmethod
    def _cup_in_grasp(world, cup):
        """The grasp frame in the cup's frame (position, quaternion)."""
        gp, gq = world.robot.grasp_pose()
        cp, cq = world.pose(cup.name)
        ip, iq = pb.invertTransform(list(cp), list(cq))
        return pb.multiplyTransforms(ip, iq, list(gp), list(gq))

    def expert(self, world):
        rho, zh = handle_hole(self.ms)
        z0 = COM_Z * self.ms
        branches = self._assignments(world)[: self.n_target]
        base = np.array(ROBOT_BASE[:2])
        cups = sorted(self.cups, key=lambda c: np.linalg.norm(world.pose(c.name)[0][:2] - base))
        for cup, b in zip(cups, branches):
            grasp, yaw, sign = self._plan_grasp(world, cup, b, rho, zh, z0)
            yield self.act(grasp, yaw, open_=False)
            # the cup's pose in the grasp frame, in 3D: a cup tipped a little by the closing fingers is set
            # upright at the branch by tilting the hand
            in_cup = self._cup_in_grasp(world, cup)
            pre, h_yaw = self._hole_poses(b, b["s_pre"], sign, rho, zh, z0)
            fin, _ = self._hole_poses(b, b["s_fin"], sign, rho, zh, z0)

            def grip(centre, h_yaw=h_yaw, in_cup=in_cup):
                pos, quat = pb.multiplyTransforms(list(centre), quat_rpy(yaw=h_yaw), *in_cup)
                return np.array(pos), quat_to_euler(quat)

            # high above the pre-threading point (clear of the tree), lower where the arm cannot reach so high
            # (and straight to it, through the planner's lifted approach, where it cannot reach above it at all)
            at_pre, e = grip(pre)
            for high_z in np.linspace(self.tree_top + 0.03 + z0, pre[2] + 0.03, 6):
                above, _ = grip((pre[0], pre[1], high_z))
                if world.reachable(above, euler_to_quat(e)):
                    yield self.act(above, open_=False, euler=e)
                    # the cup may have turned in the fingers on the way (lifted, carried across): its pose in
                    # the grasp frame measured again above the branch, so the handle's hole meets the branch
                    now = self._cup_in_grasp(world, cup)
                    now_pre, now_e = grip(pre, in_cup=now)
                    if (world.reachable(now_pre, euler_to_quat(now_e))
                            and world.reachable(grip(fin, in_cup=now)[0], euler_to_quat(now_e))):
                        in_cup, at_pre, e = now, now_pre, now_e
                    break
            yield self.act(at_pre, open_=False, euler=e)
            yield self.act(grip(fin, in_cup=in_cup)[0], open_=True, ignore_collisions=True, euler=e)
            g, _ = world.robot.grasp_pose()
            up = max(g[2] + 0.05, self.tree_top + 0.04)
            yield self.act((g[0], g[1], up), open_=True, ignore_collisions=True, euler=e)

    def hanging(self, world) -> list[str]:
        out = []
        for cup in self.cups:
            if (touching(world, cup.body, self.tree.body) and not touching(world, cup.body, world.table)
                    and not touching(world, cup.body, world.robot.id)):
                out.append(cup.name)
        return out

    def success(self, world):
        return bool(len(self.hanging(world)) >= self.n_target and not world.grasped_objects())
