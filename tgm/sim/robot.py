"""Franka Panda: loading with low-poly visuals, IK, and a Cartesian motion layer driven through physics.

The collision meshes serve as visuals (the visual meshes make rendering slow); IK runs ``sim.ik_iterations``
iterations (millimetre accuracy at the default); grasps hold through finger friction, friction anchors and a
gear constraint between the fingers (PyBullet ignores the URDF's mimic tag). Measurements: docs/decisions.md.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data

from tgm.core.io import atomic_write_text, cache_dir

ARM_JOINTS = list(range(7))
FINGER_JOINTS = [9, 10]
GRASP_LINK = 11          # panda_grasptarget, between the fingertips
REST_POSE = [0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785]
FINGER_OPEN = 0.04
ROBOT_BASE = (-0.45, 0.0, 0.0)
ARM_LINKS = tuple(range(7))   # panda_link1 ... panda_link7 (their collision meshes)
HAND_LINK = 8                 # panda_hand

_LINK_COLORS = {  # white arm, dark joints, grey hand: roughly the real robot's look
    **{i: (0.92, 0.92, 0.92, 1) for i in range(-1, 7)}, 7: (0.25, 0.25, 0.25, 1), 8: (0.6, 0.6, 0.6, 1),
    9: (0.3, 0.3, 0.3, 1), 10: (0.3, 0.3, 0.3, 1),
}


def low_poly_urdf() -> str:
    """A copy of pybullet_data's panda.urdf whose visual meshes are its collision meshes (absolute paths)."""
    src_dir = Path(pybullet_data.getDataPath()) / "franka_panda"
    # named by the source folder: the copy holds its absolute mesh paths, so another install needs its own copy
    tag = hashlib.sha1(src_dir.resolve().as_posix().encode()).hexdigest()[:12]
    out = cache_dir() / f"panda_lowpoly_{tag}.urdf"
    if not out.exists():
        text = (src_dir / "panda.urdf").read_text()
        text = text.replace("meshes/visual/", "meshes/collision/")
        text = re.sub(r'package://meshes/', (src_dir / "meshes").as_posix() + "/", text)
        atomic_write_text(out, text)
    return str(out)


@lru_cache(maxsize=4)
def rest_pose_boxes(margin: float = 0.01) -> np.ndarray:
    """Axis-aligned boxes [L, 2, 3] (lo, hi; metres, world) around each Panda link at ``REST_POSE``, grown by
    ``margin``: where the robot's points lie in an episode's first observation (every episode starts there)."""
    c = pb.connect(pb.DIRECT)
    try:
        robot = Panda(c)
        links = range(-1, pb.getNumJoints(robot.id, physicsClientId=c))
        boxes = [pb.getAABB(robot.id, link, physicsClientId=c) for link in links]
    finally:
        pb.disconnect(c)
    out = np.array([[np.subtract(lo, margin), np.add(hi, margin)] for lo, hi in boxes], np.float64)
    out.setflags(write=False)
    return out


def rest_pose_mask(points, boxes: np.ndarray | None = None) -> np.ndarray:
    """Which of ``points`` [N, 3] lie inside the robot's rest-pose boxes (``rest_pose_boxes()`` by default)."""
    b = rest_pose_boxes() if boxes is None else np.asarray(boxes)
    pts = np.asarray(points)
    inside = np.all((pts >= b[:, 0].min(0)) & (pts <= b[:, 1].max(0)), axis=1)    # the boxes' hull first
    idx = np.flatnonzero(inside)
    near = pts[idx, None]
    inside[idx] = np.any(np.all((near >= b[None, :, 0]) & (near <= b[None, :, 1]), axis=2), axis=1)
    return inside


@dataclass
class MotionResult:
    reached: bool
    position_error_m: float
    ik_failed: bool = False
    collided: bool = False


class Panda:
    def __init__(self, client: int, ik_iterations: int = 100):
        self.c = client
        self.ik_iterations = ik_iterations
        self.id = pb.loadURDF(low_poly_urdf(), ROBOT_BASE, [0, 0, 0, 1], useFixedBase=True,
                              flags=pb.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS, physicsClientId=client)
        for link, color in _LINK_COLORS.items():
            pb.changeVisualShape(self.id, link, rgbaColor=color, physicsClientId=client)
        info = [pb.getJointInfo(self.id, j, physicsClientId=client) for j in ARM_JOINTS]
        self.lower = [i[8] for i in info]
        self.upper = [i[9] for i in info]
        self.ranges = [u - l for l, u in zip(self.lower, self.upper)]
        self.max_force = [87, 87, 87, 87, 12, 12, 12]
        for j in FINGER_JOINTS:
            pb.changeDynamics(self.id, j, lateralFriction=1.5, spinningFriction=0.003, frictionAnchor=True,
                              physicsClientId=client)
        gear = pb.createConstraint(self.id, FINGER_JOINTS[0], self.id, FINGER_JOINTS[1], pb.JOINT_GEAR,
                                   [1, 0, 0], [0, 0, 0], [0, 0, 0], physicsClientId=client)
        pb.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50, physicsClientId=client)
        self.gripper_target = FINGER_OPEN
        self.reset()

    # --- state -------------------------------------------------------------------------------------------
    def reset(self, joints=None) -> None:
        q = REST_POSE if joints is None else joints
        for j, v in zip(ARM_JOINTS, q):
            pb.resetJointState(self.id, j, v, 0.0, physicsClientId=self.c)
        for j in FINGER_JOINTS:
            pb.resetJointState(self.id, j, FINGER_OPEN, 0.0, physicsClientId=self.c)
        self.gripper_target = FINGER_OPEN
        self.hold(list(q))
        self._command_gripper()

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = pb.getJointStates(self.id, ARM_JOINTS + FINGER_JOINTS, physicsClientId=self.c)
        return (np.array([s[0] for s in states], np.float32), np.array([s[1] for s in states], np.float32))

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        s = pb.getLinkState(self.id, GRASP_LINK, computeForwardKinematics=True, physicsClientId=self.c)
        return np.array(s[4]), np.array(s[5])

    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        s = pb.getLinkState(self.id, link, computeForwardKinematics=True, physicsClientId=self.c)
        return np.array(s[4]), np.array(s[5])

    def finger_width(self) -> float:
        return float(sum(pb.getJointState(self.id, j, physicsClientId=self.c)[0] for j in FINGER_JOINTS))

    @property
    def is_open(self) -> bool:
        return self.gripper_target > FINGER_OPEN / 2

    # --- commands ----------------------------------------------------------------------------------------
    def ik(self, position, quaternion) -> np.ndarray:
        q = pb.calculateInverseKinematics(
            self.id, GRASP_LINK, list(position), list(quaternion), lowerLimits=self.lower,
            upperLimits=self.upper, jointRanges=self.ranges, restPoses=REST_POSE,
            maxNumIterations=self.ik_iterations, residualThreshold=1e-5, physicsClientId=self.c)
        return np.clip(np.array(q[:7]), self.lower, self.upper)

    def ik_error(self, q, position, quaternion) -> tuple[float, float]:
        """Position (m) and angle (rad) error of joint configuration q for the target pose (FK by reset)."""
        saved = [pb.getJointState(self.id, j, physicsClientId=self.c)[:2] for j in ARM_JOINTS]
        for j, v in zip(ARM_JOINTS, q):
            pb.resetJointState(self.id, j, v, physicsClientId=self.c)
        p, o = self.grasp_pose()
        for j, (v, dv) in zip(ARM_JOINTS, saved):
            pb.resetJointState(self.id, j, v, dv, physicsClientId=self.c)
        from tgm.core.geometry import quat_angle

        return float(np.linalg.norm(p - np.asarray(position))), quat_angle(o, quaternion)

    def ik_from_rest_ok(self, position, quaternion, tol_m: float = 0.01) -> bool:
        """Whether IK started from the rest pose reaches the target (the arm's state is restored after)."""
        saved = [pb.getJointState(self.id, j, physicsClientId=self.c)[:2] for j in ARM_JOINTS]
        for j, v in zip(ARM_JOINTS, REST_POSE):
            pb.resetJointState(self.id, j, v, physicsClientId=self.c)
        q = self.ik(position, quaternion)
        err, ang = self.ik_error(q, position, quaternion)
        for j, (v, dv) in zip(ARM_JOINTS, saved):
            pb.resetJointState(self.id, j, v, dv, physicsClientId=self.c)
        return err <= tol_m and ang <= 0.1

    def ik_restarts(self, position, quaternion, starts: int = 64, seed: int = 0, tol_m: float = 0.01):
        """A joint configuration reaching the target by IK from the first of ``starts`` starting points that
        works (the rest pose, then random configurations within the limits), or None: a robust solve, as
        RLBench's action mode samples IK configurations. The arm's state is restored after."""
        rng = np.random.default_rng(seed)
        saved = [pb.getJointState(self.id, j, physicsClientId=self.c)[:2] for j in ARM_JOINTS]
        try:
            for k in range(int(starts)):
                start = REST_POSE if k == 0 else rng.uniform(self.lower, self.upper)
                for j, v in zip(ARM_JOINTS, start):
                    pb.resetJointState(self.id, j, float(v), physicsClientId=self.c)
                q = self.ik(position, quaternion)
                err, ang = self.ik_error(q, position, quaternion)
                if err <= tol_m and ang <= 0.1:
                    return q
        finally:
            for j, (v, dv) in zip(ARM_JOINTS, saved):
                pb.resetJointState(self.id, j, v, dv, physicsClientId=self.c)
        return None

    def ik_restarts_ok(self, position, quaternion, starts: int = 64, seed: int = 0, tol_m: float = 0.01) -> bool:
        """Whether ``ik_restarts`` finds a configuration."""
        return self.ik_restarts(position, quaternion, starts, seed, tol_m) is not None

    def hold(self, q) -> None:
        pb.setJointMotorControlArray(self.id, ARM_JOINTS, pb.POSITION_CONTROL, targetPositions=list(q),
                                     forces=self.max_force, positionGains=[0.3] * 7, velocityGains=[1.0] * 7,
                                     physicsClientId=self.c)

    def set_gripper(self, open_: bool) -> None:
        self.gripper_target = FINGER_OPEN if open_ else 0.0
        self._command_gripper()

    def _command_gripper(self) -> None:
        for j in FINGER_JOINTS:
            pb.setJointMotorControl2(self.id, j, pb.POSITION_CONTROL, targetPosition=self.gripper_target,
                                     force=40, maxVelocity=0.2, physicsClientId=self.c)
