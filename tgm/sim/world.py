"""The PyBullet world: table, room, Panda, cameras, scene objects, and the keyframe motion layer.

Frame of reference: the table top is z = 0, the robot base sits at x = -0.45 facing +x; objects live in
x in [-0.15, 0.3], y in [-0.3, 0.3]. One ``World`` owns one DIRECT physics client and is reset per episode
(``resetSimulation``), which makes an episode a pure function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pybullet as pb

from tgm.core.action import Action, symmetric_grasp_euler
from tgm.core.bounds import ACTION_BOUNDS
from tgm.core.geometry import euler_to_quat, quat_angle
from tgm.sim import cameras as cams
from tgm.sim.colors import palette_name, rgba
from tgm.sim.robot import ARM_JOINTS, ARM_LINKS, FINGER_JOINTS, HAND_LINK, MotionResult, Panda

TABLE_HALF = (0.6, 0.7, 0.375)     # the table is a solid block from the floor (z = -0.75) to z = 0
TABLE_COLOR = (0.62, 0.5, 0.38)
FLOOR_Z = -0.75
WORKSPACE = (ACTION_BOUNDS[:3], ACTION_BOUNDS[3:])   # reachable, rendered region (inside SCENE_BOUNDS)


@dataclass
class Obj:
    """A scene object: body id plus what tasks and perturbations need to know about it."""
    name: str
    body: int
    kind: str                       # box | cylinder | mesh | multibody
    size: tuple                     # half extents (box) or (radius, half height) (cylinder); after scaling
    color: tuple
    role: str | None = None         # "manipulated" | "receiver" | "distractor" | None
    links: list[int] = field(default_factory=lambda: [-1])
    scale: float = 1.0
    semantic_color: bool = False    # the instruction names this colour: colour perturbations leave it alone



def motion_waypoints(start, start_q, position, quaternion, ignore_collisions: bool) -> list[tuple]:
    """The motion layer's path from the grasp pose (start, start_q) to a target: [(position, quaternion)], the
    target last. A lifted approach (up, across, down, 6 cm above the higher end) when collisions are not
    ignored and the move is not a short one; a straight path otherwise."""
    start = np.asarray(start)
    waypoints = []
    if not ignore_collisions:
        lift = max(start[2], position[2]) + 0.06
        horizontal = np.linalg.norm(np.asarray(position[:2]) - start[:2])
        if horizontal > 0.03:
            if lift - start[2] > 0.01:
                waypoints.append((np.array([start[0], start[1], lift]), start_q))
            if lift - position[2] > 0.01:
                waypoints.append((np.array([position[0], position[1], lift]), np.asarray(quaternion)))
    waypoints.append((np.asarray(position, float), np.asarray(quaternion, float)))
    return waypoints

class World:
    def __init__(self, image_size: int = 128, camera_names=cams.CAMERA_NAMES, control_hz: float = 5.0,
                 physics_hz: float = 240.0, ik_iterations: int = 100):
        self.c = pb.connect(pb.DIRECT)
        self.image_size = image_size
        self.camera_names = list(camera_names)
        unknown = set(self.camera_names) - set(cams.CAMERA_NAMES)
        if unknown:
            raise ValueError(f"unknown camera(s) {sorted(unknown)}; valid: {list(cams.CAMERA_NAMES)}")
        self.physics_hz = physics_hz
        self.steps_per_frame = max(1, int(round(physics_hz / control_hz)))
        self.control_hz = physics_hz / self.steps_per_frame
        self.ik_iterations = ik_iterations
        self.recorder: Callable[[], None] | None = None
        self.perturbation = None
        self._step_count = 0

    # --- scene -------------------------------------------------------------------------------------------
    def reset(self, perturbation=None) -> None:
        """Empty the world and build the room, table and robot. ``perturbation``: a tgm.sim.perturb state."""
        pb.resetSimulation(physicsClientId=self.c)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.c)
        pb.setTimeStep(1.0 / self.physics_hz, physicsClientId=self.c)
        pb.setPhysicsEngineParameter(numSolverIterations=60, deterministicOverlappingPairs=1,
                                     physicsClientId=self.c)
        self.perturbation = perturbation
        self.objects: dict[str, Obj] = {}
        # called after every physics step with the world (tasks that track events, e.g. button presses)
        self.step_hooks: list[Callable[["World"], None]] = []
        self.camera_poses = {n: cams.CameraPose(*map(np.asarray, p[:3]), p[3])
                             for n, p in cams.STATIC_CAMERAS.items()}
        self.light_color = None
        # The room (a floor below the table) is built only when the Background Texture factor needs something
        # to texture: it lies outside the scene bounds, so no point cloud ever contains it, and large surfaces
        # are what TinyRenderer spends its time on (~40% of a frame).
        self.floor = None
        if perturbation is not None and "background_texture" in perturbation.active:
            self.floor = self._static_box((1.6, 1.6, 0.01), (0.1, 0, FLOOR_Z - 0.01), (0.35, 0.35, 0.38))
        self.table = self._static_box(TABLE_HALF, (0.05, 0.0, -TABLE_HALF[2]), TABLE_COLOR, friction=0.8)
        self.robot = Panda(self.c, self.ik_iterations)
        self._step_count = 0

    def _static_box(self, half, pos, color, friction=1.0) -> int:
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba(color), physicsClientId=self.c)
        body = pb.createMultiBody(0, col, vis, pos, physicsClientId=self.c)
        pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=self.c)
        return body

    def _role_scale(self, role: str | None) -> float:
        return self.perturbation.scale_for(role) if self.perturbation is not None else 1.0

    def add_box(self, name: str, half_extents, position, color, mass: float = 0.1, orientation=(0, 0, 0, 1),
                role: str | None = None, friction: float = 1.0, scalable: bool = True,
                semantic_color: bool = False) -> Obj:
        s = self._role_scale(role) if scalable else 1.0
        half = tuple(float(h) * s for h in half_extents)
        pos = list(position)
        if s != 1.0 and mass > 0:   # resting objects keep their bottom on the surface they were placed on
            pos[2] += half[2] - float(half_extents[2])
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self.c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba(color), physicsClientId=self.c)
        body = pb.createMultiBody(mass, col, vis, pos, orientation, physicsClientId=self.c)
        self._dynamics(body, friction)
        return self._register(Obj(name, body, "box", half, tuple(color), role, scale=s,
                                  semantic_color=semantic_color))

    def add_cylinder(self, name: str, radius: float, half_height: float, position, color, mass: float = 0.1,
                     orientation=(0, 0, 0, 1), role: str | None = None, friction: float = 1.0,
                     scalable: bool = True, semantic_color: bool = False) -> Obj:
        s = self._role_scale(role) if scalable else 1.0
        r, hh = radius * s, half_height * s
        pos = list(position)
        if s != 1.0 and mass > 0:
            pos[2] += hh - half_height
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=2 * hh, physicsClientId=self.c)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=2 * hh, rgbaColor=rgba(color),
                                   physicsClientId=self.c)
        body = pb.createMultiBody(mass, col, vis, pos, orientation, physicsClientId=self.c)
        self._dynamics(body, friction)
        return self._register(Obj(name, body, "cylinder", (r, hh), tuple(color), role, scale=s,
                                  semantic_color=semantic_color))

    def add_compound(self, name: str, parts: list[tuple], position, color, mass: float = 0.1,
                     orientation=(0, 0, 0, 1), role: str | None = None, friction: float = 1.0,
                     scalable: bool = True, semantic_color: bool = False) -> Obj:
        """A rigid body made of boxes: ``parts`` = [(half_extents, offset), ...] (scaled together)."""
        if not 1 <= len(parts) <= 16:   # PyBullet's shape arrays crash the process beyond 16 shapes
            raise ValueError(f"add_compound takes 1 to 16 boxes, got {len(parts)}; split {name!r} into bodies")
        s = self._role_scale(role) if scalable else 1.0
        halves = [[h * s for h in p[0]] for p in parts]
        offsets = [[o * s for o in p[1]] for p in parts]
        n = len(parts)
        col = pb.createCollisionShapeArray([pb.GEOM_BOX] * n, halfExtents=halves, collisionFramePositions=offsets,
                                           physicsClientId=self.c)
        vis = pb.createVisualShapeArray([pb.GEOM_BOX] * n, halfExtents=halves, visualFramePositions=offsets,
                                        rgbaColors=[rgba(color)] * n, physicsClientId=self.c)
        body = pb.createMultiBody(mass, col, vis, list(position), orientation, physicsClientId=self.c)
        self._dynamics(body, friction)
        return self._register(Obj(name, body, "compound", (s,), tuple(color), role, scale=s,
                                  semantic_color=semantic_color))

    def register(self, name: str, body: int, kind: str, size: tuple, color, role: str | None = None,
                 links=None, semantic_color: bool = False) -> Obj:
        """Register a body a task built itself (articulated cabinets, taps ...)."""
        return self._register(Obj(name, body, kind, tuple(size), tuple(color), role,
                                  links=list(links) if links is not None else [-1],
                                  semantic_color=semantic_color))

    def _register(self, obj: Obj) -> Obj:
        if obj.name in self.objects:
            raise ValueError(f"object name {obj.name!r} used twice")
        self.objects[obj.name] = obj
        return obj

    def _dynamics(self, body: int, friction: float) -> None:
        pb.changeDynamics(body, -1, lateralFriction=friction, spinningFriction=0.002, rollingFriction=0.0001,
                          physicsClientId=self.c)

    def set_color(self, obj: Obj, color, texture_id: int | None = None) -> None:
        for link in obj.links:
            kw = {"textureUniqueId": texture_id} if texture_id is not None else {}
            pb.changeVisualShape(obj.body, link, rgbaColor=rgba(color), physicsClientId=self.c, **kw)

    # --- state queries -----------------------------------------------------------------------------------
    def pose(self, name_or_body) -> tuple[np.ndarray, np.ndarray]:
        body = self.objects[name_or_body].body if isinstance(name_or_body, str) else name_or_body
        p, q = pb.getBasePositionAndOrientation(body, physicsClientId=self.c)
        return np.array(p), np.array(q)

    def contacts(self, a: int, b: int, link_a: int | None = None) -> list:
        kw = {} if link_a is None else {"linkIndexA": link_a}
        return pb.getContactPoints(bodyA=a, bodyB=b, physicsClientId=self.c, **kw)

    def is_grasped(self, name_or_body) -> bool:
        body = self.objects[name_or_body].body if isinstance(name_or_body, str) else name_or_body
        fingers = [bool(self.contacts(self.robot.id, body, link_a=j)) for j in FINGER_JOINTS]
        return all(fingers) and not self.robot.is_open

    def grasped_objects(self) -> list[str]:
        return [n for n, o in self.objects.items() if o.role != "static" and self.is_grasped(o.body)]

    # --- simulation --------------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.c)
            self._step_count += 1
            for hook in self.step_hooks:
                hook(self)
            if self.recorder is not None and self._step_count % self.steps_per_frame == 0:
                self.recorder()

    def settle(self, seconds: float = 0.3) -> None:
        self.step(int(seconds * self.physics_hz))

    def observe(self, semantic: bool = False) -> dict:
        """Render every camera; returns rgb [C,H,W,3] uint8, depth [C,H,W] float32, intrinsics, extrinsics and
        ``robot`` uint8 [C,H,W] (1 on the robot's pixels); with ``semantic`` also ``semantic`` uint8 [C,H,W], the
        label bits of ``Episode.semantic`` (``MASK_NAMED`` on objects whose colour the instruction names,
        ``Obj.semantic_color``, the mask the colour-swap augmentation recolours; ``MASK_ROBOT`` on the robot)."""
        from tgm.core.types import MASK_NAMED, MASK_ROBOT

        rgbs, depths, ks, exts, masks, robots = [], [], [], [], [], []
        light = self.light_color
        named = np.array([o.body for o in self.objects.values() if o.semantic_color], np.int32) if semantic else None
        for name in self.camera_names:
            if name == "wrist":
                pose = cams.wrist_pose(*self.robot.link_pose(8))
            else:
                pose = self.camera_poses[name]
            rgb, depth, k, ext, seg = cams.render(self.c, pose, self.image_size, light_color=light,
                                                  segmentation=True)
            rgbs.append(rgb), depths.append(depth), ks.append(k), exts.append(ext)
            body = seg & 0xFFFFFF
            robots.append((body == self.robot.id).astype(np.uint8))
            if semantic:
                masks.append((np.isin(body, named) * MASK_NAMED + robots[-1] * MASK_ROBOT).astype(np.uint8))
        q, dq = self.robot.joint_state()
        pos, quat = self.robot.grasp_pose()
        out = {
            "rgb": np.stack(rgbs), "depth": np.stack(depths), "intrinsics": np.stack(ks),
            "extrinsics": np.stack(exts), "camera_names": list(self.camera_names),
            "gripper_pose": np.concatenate([pos, quat]).astype(np.float32),
            "gripper_open": np.float32(self.robot.is_open), "joint_positions": q, "joint_velocities": dq,
            "robot": np.stack(robots),
        }
        if semantic:
            out["semantic"] = np.stack(masks)
        return out

    def scene_colors(self) -> list[str]:
        """Palette names of the colours of the objects the instruction does not name (what a colour swap must
        not turn the named object into)."""
        return sorted({c for o in self.objects.values() if not o.semantic_color
                       if (c := palette_name(o.color)) is not None})

    # --- the motion layer: one keyframe action -----------------------------------------------------------
    def execute(self, action: Action, speed_m_s: float = 0.5) -> MotionResult:
        """Move the grasp frame to the action's pose (IK + Cartesian path through physics), then set the
        gripper. A lifted approach when collisions are not ignored; a straight path when they are.

        A pose the local IK does not reach is solved as RLBench's action mode does, by sampling IK
        configurations (``ik_samples``): the pose, else the hand's half-turn symmetric grasp (the Panda's
        parallel fingers look the same), from random starts; a configuration found is reached by a joint-space
        motion (after the lift). Poses the local IK reaches (every expert keyframe) move as before."""
        position, quat = np.asarray(action.position, float), np.asarray(action.quaternion)
        if self.reachable(position, quat):
            result = self.move_to(position, quat, action.ignore_collisions, speed_m_s)
        else:
            q = self.ik_samples(position, action.euler)
            if q is None:
                return MotionResult(False, float("inf"), ik_failed=True)
            result = self.move_joints(q, position, action.ignore_collisions)
        if result.ik_failed:
            return result
        self.actuate_gripper(action.gripper_open)
        return result

    def arm_clear(self, moves, body: int, arm_margin: float, hand_margin: float, step_m: float = 0.04,
                  turn_rad: float = 0.25) -> tuple[bool, list[float]]:
        """Whether the arm's links keep ``arm_margin`` from ``body`` along ``moves`` [(position, quaternion,
        ignore_collisions, hand)] from the arm's current configuration (and the hand ``hand_margin`` on the moves
        marked ``hand``): each move along the motion layer's path (``motion_waypoints``: the lifted approach where
        collisions are not ignored), in steps of at most ``step_m`` metres and ``turn_rad`` radians solved by IK
        from the step before, as the motion tracks its path. Returns (clear, the configuration at the end); the
        arm's state is restored."""
        robot = self.robot
        saved = [pb.getJointState(robot.id, j, physicsClientId=self.c)[:2] for j in ARM_JOINTS]
        ok = True
        try:
            p0, q0 = robot.grasp_pose()
            for position, quaternion, ignore, hand in moves:
                for p1, q1 in motion_waypoints(p0, q0, position, quaternion, ignore):
                    n = max(1, int(np.ceil(max(np.linalg.norm(p1 - p0) / step_m, quat_angle(q0, q1) / turn_rad))))
                    for i in range(1, n + 1):
                        q = robot.ik(p0 + (p1 - p0) * i / n, pb.getQuaternionSlerp(list(q0), list(q1), i / n))
                        for j, v in zip(ARM_JOINTS, q):
                            pb.resetJointState(robot.id, j, v, physicsClientId=self.c)
                        near = pb.getClosestPoints(robot.id, body, max(arm_margin, hand_margin),
                                                   physicsClientId=self.c)
                        if any((c[3] in ARM_LINKS and c[8] < arm_margin)
                               or (hand and c[3] == HAND_LINK and c[8] < hand_margin) for c in near):
                            ok = False
                            break
                    if not ok:
                        break
                    p0, q0 = np.asarray(p1, float), np.asarray(q1, float)
                if not ok:
                    break
            q_end = [pb.getJointState(robot.id, j, physicsClientId=self.c)[0] for j in ARM_JOINTS]
        finally:
            for j, (v, dv) in zip(ARM_JOINTS, saved):
                pb.resetJointState(robot.id, j, v, dv, physicsClientId=self.c)
        return ok, q_end

    def ik_samples(self, position, euler, starts: int = 32):
        """A joint configuration for the pose or its symmetric grasp from ``starts`` IK starts each, or None
        (outside ``WORKSPACE``: None)."""
        lo, hi = np.asarray(WORKSPACE[0]), np.asarray(WORKSPACE[1])
        if np.any(position < lo) or np.any(position > hi):
            return None
        for e in (euler, symmetric_grasp_euler(euler)):
            q = self.robot.ik_restarts(position, euler_to_quat(e), starts, seed=self._step_count)
            if q is not None:
                return q
        return None

    def move_joints(self, q_target, position, ignore_collisions: bool, speed_rad_s: float = 1.5) -> MotionResult:
        """A joint-space motion to ``q_target`` (after lifting 6 cm straight up unless collisions are ignored),
        settled through physics; the grasp point's error to ``position`` decides ``reached``."""
        substeps = 4
        if not ignore_collisions:
            start, start_q = self.robot.grasp_pose()
            lift = np.array([start[0], start[1], max(start[2], position[2]) + 0.06])
            if lift[2] - start[2] > 0.01 and self.reachable(lift, start_q):
                self.move_to(lift, start_q, True)
        q0 = np.asarray(self.robot.joint_state()[0][:7], float)
        q1 = np.asarray(q_target, float)
        ticks = max(2, int(np.ceil(np.abs(q1 - q0).max() / speed_rad_s * self.physics_hz / substeps)))
        for i in range(1, ticks + 1):
            self.robot.hold(q0 + (q1 - q0) * i / ticks)
            self.step(substeps)
        for _ in range(int(0.6 * self.physics_hz / substeps)):
            self.robot.hold(q1)
            self.step(substeps)
            _, dq = self.robot.joint_state()
            if np.abs(dq[:7]).max() < 0.05:
                break
        pos, _ = self.robot.grasp_pose()
        err = float(np.linalg.norm(pos - np.asarray(position)))
        return MotionResult(err < 0.02, err)

    def reachable(self, position, quaternion, tol_m: float = 0.01) -> bool:
        position = np.asarray(position)
        lo, hi = np.asarray(WORKSPACE[0]), np.asarray(WORKSPACE[1])
        if np.any(position < lo) or np.any(position > hi):
            return False
        q = self.robot.ik(position, quaternion)
        err, ang = self.robot.ik_error(q, position, quaternion)
        if err <= tol_m and ang <= 0.1:
            return True
        # PyBullet's IK is local: a pose far from the current configuration may need another starting point
        return self.robot.ik_from_rest_ok(position, quaternion, tol_m)

    def reachability_probe(self, position, quaternion, starts: int = 64) -> dict:
        """Why a target is or is not reachable: inside ``WORKSPACE``; reached by the controller's check
        (``reachable``); by IK from ``starts`` random starts; the same with the gripper turned 180 degrees about
        its own axis (the Panda hand's symmetric grasp)."""
        position = np.asarray(position, float)
        lo, hi = np.asarray(WORKSPACE[0]), np.asarray(WORKSPACE[1])
        inside = bool(np.all(position >= lo) and np.all(position <= hi))
        _, flipped = pb.multiplyTransforms([0, 0, 0], list(quaternion), [0, 0, 0], [0, 0, 1, 0])
        probe = {"in_workspace": inside, "controller": bool(self.reachable(position, quaternion))}
        probe["restarts"] = inside and self.robot.ik_restarts_ok(position, quaternion, starts)
        probe["restarts_symmetric_yaw"] = inside and self.robot.ik_restarts_ok(position, flipped, starts)
        return probe

    def object_box(self, margin_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """The axis-aligned box around every scene object (all links), ``margin_m`` wider in x and y, from 1 cm
        below the table to 0.3 m above the highest object: the task's object region for the failure analysis."""
        los, his = [], []
        for obj in self.objects.values():
            for link in obj.links:
                lo, hi = pb.getAABB(obj.body, link, physicsClientId=self.c)
                los.append(lo), his.append(hi)
        if not los:
            return np.asarray(WORKSPACE[0], float), np.asarray(WORKSPACE[1], float)
        lo, hi = np.min(los, axis=0), np.max(his, axis=0)
        m = np.array([margin_m, margin_m, 0.0])
        return np.array([*(lo - m)[:2], -0.01]), np.array([*(hi + m)[:2], hi[2] + 0.3])

    def move_to(self, position, quaternion, ignore_collisions: bool, speed_m_s: float = 0.5) -> MotionResult:
        if not self.reachable(position, quaternion):
            return MotionResult(False, float("inf"), ik_failed=True)
        start, start_q = self.robot.grasp_pose()
        waypoints = motion_waypoints(start, start_q, position, quaternion, ignore_collisions)
        collided = False
        p0, q0 = start, start_q
        substeps = 4
        for p1, q1 in waypoints:
            dist = float(np.linalg.norm(p1 - p0))
            ang = quat_angle(q0, q1)
            ticks = max(2, int(np.ceil(max(dist / speed_m_s, ang / 2.0) * self.physics_hz / substeps)))
            for i in range(1, ticks + 1):
                t = i / ticks
                p = p0 + (p1 - p0) * t
                q = pb.getQuaternionSlerp(list(q0), list(q1), t)
                self.robot.hold(self.robot.ik(p, q))
                self.step(substeps)
            p0, q0 = p1, q1
        # settle on the target
        target_q = self.robot.ik(position, quaternion)
        for _ in range(int(0.6 * self.physics_hz / substeps)):
            self.robot.hold(target_q)
            self.step(substeps)
            pos, _ = self.robot.grasp_pose()
            _, dq = self.robot.joint_state()
            if np.linalg.norm(pos - position) < 0.004 and np.abs(dq[:7]).max() < 0.05:
                break
            target_q = self.robot.ik(position, quaternion)
        pos, _ = self.robot.grasp_pose()
        err = float(np.linalg.norm(pos - np.asarray(position)))
        return MotionResult(err < 0.02, err, collided=collided)

    def actuate_gripper(self, open_: bool) -> None:
        if open_ == self.robot.is_open:
            return
        self.robot.set_gripper(open_)
        prev = self.robot.finger_width()
        for i in range(int(0.8 * self.physics_hz / 4)):
            self.step(4)
            w = self.robot.finger_width()
            if i > 3 and abs(w - prev) < 1e-4:
                break
            prev = w

    def close(self) -> None:
        # client ids are reused after a disconnect: never disconnect twice (it could close another world)
        if getattr(self, "c", None) is None:
            return
        c, self.c = self.c, None
        try:
            pb.disconnect(c)
        except pb.error:
            pass

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def down_quat(yaw: float = 0.0) -> tuple:
    """Grasp orientation pointing down with the fingers' closing axis rotated by yaw about world z."""
    return euler_to_quat((np.pi, 0.0, yaw))


def yaw_of(quat) -> float:
    """Yaw (rotation about world z) of a quaternion xyzw, as PyBullet computes it."""
    return float(pb.getEulerFromQuaternion(list(quat))[2])
