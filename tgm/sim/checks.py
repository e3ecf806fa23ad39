"""PyBullet checkers for the cleaning remedies (tgm.data.cleaning.Checkers): IK feasibility and swept collision.

``scene_checkers(episode, env_options=...)`` rebuilds the episode's scene (a pure function of (task, seed,
perturbation) and the simulator settings: ``TgmEnv(task, perturbation=..., **env_options).reset_state_only(seed)``
with ``env_options = tgm.sim.env.env_options(cfg.sim)``, so IK runs with the configured iterations and rates; one
cached env per (task, perturbation, options) in the process; nothing is ever rendered with it) and returns

- ``ik_feasible(position, quat_xyzw)``: ``World.reachable`` with the arm reset to its rest pose first, so the
  answer does not depend on earlier queries (IK is seeded by the current joint state); a position below the
  workspace floor (z < -0.005, in the table) is asked at the floor: the -z probe of a keyframe on the table is
  a table question, not a kinematic limit (without this every grasp 1.5 cm above the table "retreats");
- ``segment_collides(p0, p1)``: a sphere of ``radius`` (default 0.04 m, the gripper's bounding volume around the
  grasp frame) swept in ``step`` increments along the path the motion layer executes between the two targets
  (``tgm.sim.world.motion_waypoints``: the lifted approach of a collision-aware motion; the remedy is for the
  motions that this low-level planner does not keep free; ``path="straight"`` sweeps the line), tested with ``getClosestPoints`` on a
  temporary collision-only probe body against every scene body except the robot and the object carried at that
  time. Keyframes legitimately touch things (a grasp, a push, a handle, the table), so: the sphere is not tested
  within ``endpoint_margin`` of either end; a body link the sphere already touches at either endpoint (the
  block being pushed, the handle being pulled, the block just released) is not an obstacle of that segment;
  contacts with points lower than ``table_tolerance`` (0.005 m) above the table top are ignored (the table
  top and what lies flat on it: target plates, dirt); and the table / floor count only where the segment's
  centre line itself goes more than 0.005 m below the lower endpoint and the table top. A motion the expert
  flagged ignore-collisions (a push, a wipe, an insertion) never collides: its contact is intended (the
  target is matched to the nearest expert keyframe within 1 cm; ``skip_intended_contact=False`` turns this off).

Objects move during a demonstration, the rebuilt scene is the initial one. The checker follows the grasps: the
segment's time is the demonstrated frame nearest to ``p0``; an object grasped before that time and released
since is placed where the gripper released it (its grasp-frame offset kept); an object in the gripper at that
time is excluded. Objects pushed without a grasp stay at their initial poses (a known approximation).
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tgm.core.types import Checkers
from tgm.sim.world import motion_waypoints

_ENVS: dict = {}

RADIUS_M = 0.04
STEP_M = 0.01
ENDPOINT_MARGIN_M = 0.03
TABLE_TOLERANCE_M = 0.005
_NO_TURN = np.array([0.0, 0.0, 0.0, 1.0])   # the sweep follows positions only
GRASP_CONTACT_M = 0.02   # a body this close to the grasp frame when the gripper closes is the grasped one


def scene_env(task: str, perturbation: str | None = None, env_options: dict | None = None):
    """The process's cached environment for (task, perturbation, env_options) (no rendering is ever done with
    it, so the image size is always the smallest). ``env_options``: ``tgm.sim.env.env_options(cfg.sim)``;
    None: ``TgmEnv``'s defaults."""
    from tgm.sim.env import TgmEnv

    opts = {k: v for k, v in (env_options or {}).items() if k not in ("image_size", "cameras")}
    key = (task, perturbation or None, tuple(sorted(opts.items())))
    env = _ENVS.get(key)
    if env is None:
        env = _ENVS[key] = TgmEnv(task, image_size=16, perturbation=perturbation or None, **opts)
    return env


def close_all() -> None:
    while _ENVS:
        _, env = _ENVS.popitem()
        env.close()


def _mul(pa, qa, pb_, qb):
    return pb.multiplyTransforms(list(pa), list(qa), list(pb_), list(qb))


def _inv(p, q):
    return pb.invertTransform(list(p), list(q))


class SceneChecker:
    """IK and swept-sphere collision queries against one episode's rebuilt scene."""

    def __init__(self, ep, radius: float = RADIUS_M, step: float = STEP_M,
                 endpoint_margin: float = ENDPOINT_MARGIN_M, table_tolerance: float = TABLE_TOLERANCE_M,
                 skip_intended_contact: bool = True, env_options: dict | None = None, path: str = "planned"):
        self.env = scene_env(ep.task, ep.perturbation, env_options)
        self.env.reset_state_only(int(ep.seed))
        self.world = w = self.env.world
        self.c = w.c
        self.radius, self.step, self.margin, self.table_tol = radius, step, endpoint_margin, table_tolerance
        self.skip_intended = skip_intended_contact
        if path not in ("planned", "straight"):
            raise ValueError(f"path must be 'planned' or 'straight', got {path!r}")
        self.path = path
        self.pos = np.asarray(ep.gripper_pose[:, :3], np.float64)
        self.quat = np.asarray(ep.gripper_pose[:, 3:7], np.float64)
        self.open = np.asarray(ep.gripper_open).reshape(-1) > 0.5
        robot = w.robot.id
        self.ground = {b for b in (w.table, w.floor)}
        bodies = [pb.getBodyUniqueId(i, physicsClientId=self.c) for i in range(pb.getNumBodies(physicsClientId=self.c))]
        self.bodies = [b for b in bodies if b != robot and b not in self.ground]
        self.movable = [b for b in self.bodies if pb.getDynamicsInfo(b, -1, physicsClientId=self.c)[0] > 0]
        self.initial = {b: pb.getBasePositionAndOrientation(b, physicsClientId=self.c) for b in self.movable}
        shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=radius, physicsClientId=self.c)
        self.probe = pb.createMultiBody(0, shape, -1, [0, 0, -5], physicsClientId=self.c)
        self._timeline = self._grasp_timeline()
        self.queries = {"ik": 0, "segments": 0, "collisions": 0, "intended_contact": 0}
        ka = np.asarray(ep.keyframe_actions, np.float64).reshape(-1, 8)
        self.kf_pos, self.kf_ignore = ka[:, :3], ka[:, 7] > 0.5
        self._state_frame: int | None = None

    # --- grasp timeline ---------------------------------------------------------------------------------
    def _touching(self, p) -> int | None:
        """The movable body nearest the grasp frame at p, if within GRASP_CONTACT_M + the probe radius."""
        pb.resetBasePositionAndOrientation(self.probe, list(p), [0, 0, 0, 1], physicsClientId=self.c)
        best, best_d = None, GRASP_CONTACT_M
        for b in self.movable:
            pts = pb.getClosestPoints(self.probe, b, GRASP_CONTACT_M + self.radius, physicsClientId=self.c)
            for pt in pts:
                d = pt[8] + self.radius      # distance from the sphere centre (the grasp frame) to the body
                if d < best_d:
                    best, best_d = b, d
        return best

    def _grasp_timeline(self) -> list[tuple]:
        """[(close_frame, open_frame or None, body or None, offset (pos, quat) of the body in the grasp frame)]."""
        out = []
        t = len(self.open)
        f = 0
        poses = dict(self.initial)
        while f < t:
            if not self.open[f] and (f == 0 or self.open[f - 1]):
                fc = f
                fo = next((g for g in range(fc + 1, t) if self.open[g]), None)
                self._apply(poses)
                body = self._touching(self.pos[fc])
                off = None
                if body is not None:
                    off = _mul(*_inv(self.pos[fc], self.quat[fc]), *poses[body])
                    if fo is not None:
                        poses[body] = _mul(self.pos[fo], self.quat[fo], *off)
                out.append((fc, fo, body, off))
                f = fo if fo is not None else t
            f += 1
        self._apply(self.initial)
        return out

    def _apply(self, poses: dict) -> None:
        for b, (p, q) in poses.items():
            pb.resetBasePositionAndOrientation(b, list(p), list(q), physicsClientId=self.c)

    def state_at(self, frame: int) -> int | None:
        """Place the objects as they are at ``frame``; return the body carried then (or None)."""
        poses = dict(self.initial)
        carried = None
        for fc, fo, body, off in self._timeline:
            if fc > frame or body is None:
                continue
            if fo is not None and fo <= frame:
                poses[body] = _mul(self.pos[fo], self.quat[fo], *off)
            else:
                carried = body
        self._apply(poses)
        return carried

    def frame_of(self, p0) -> int:
        """The demonstrated frame a motion starting at p0 leaves from: the nearest one, moved forward over the
        frames that stay as close (a keyframe is held for several frames: the motion leaves after them)."""
        d = np.linalg.norm(self.pos - np.asarray(p0, np.float64)[None], axis=1)
        f = int(np.argmin(d))
        while f + 1 < len(d) and d[f + 1] <= d.min() + 0.005:
            f += 1
        return f

    # --- the two checks ---------------------------------------------------------------------------------
    def ik_feasible(self, position, quat) -> bool:
        from tgm.sim.robot import ARM_JOINTS, REST_POSE
        from tgm.sim.world import WORKSPACE

        self.queries["ik"] += 1
        rid = self.world.robot.id
        for j, v in zip(ARM_JOINTS, REST_POSE):
            pb.resetJointState(rid, j, v, 0.0, physicsClientId=self.c)
        p = np.array(position, np.float64)
        # a probe below the workspace floor (the table top) is a table question, not a kinematic limit: the
        # clearance remedy deals with the table; IK is asked at the floor instead
        p[2] = max(p[2], WORKSPACE[0][2])
        return bool(self.world.reachable(p, np.asarray(quat, np.float64)))

    def intended_contact(self, p1) -> bool:
        """Whether the motion into p1 is one the expert flagged ignore-collisions (a push, a wipe, an
        insertion: the contact is the point of the motion, not an obstacle). p1 matched to the nearest expert
        keyframe target within 1 cm."""
        if self.kf_pos.shape[0] == 0:
            return False
        d = np.linalg.norm(self.kf_pos - np.asarray(p1, np.float64)[None], axis=1)
        j = int(np.argmin(d))
        return bool(d[j] < 0.01 and self.kf_ignore[j])

    def sweep(self, p0, p1) -> tuple[np.ndarray, np.ndarray]:
        """Points every ``step`` along the path the motion layer executes from p0 to p1 (``path="planned"``:
        ``motion_waypoints``' lifted approach; ``"straight"``: the line) and their arc length from p0."""
        corners = [p0]
        if self.path == "planned":
            corners += [w[0] for w in motion_waypoints(p0, _NO_TURN, p1, _NO_TURN, False)]
        else:
            corners.append(p1)
        pts, along, done = [p0[None]], [np.zeros(1)], 0.0
        for a, b in zip(corners[:-1], corners[1:]):
            length = float(np.linalg.norm(b - a))
            ts = np.linspace(0.0, 1.0, max(1, int(np.ceil(length / self.step))) + 1)[1:]
            pts.append(a[None] + ts[:, None] * (b - a)[None])
            along.append(done + ts * length)
            done += length
        return np.concatenate(pts), np.concatenate(along)

    def _obstacle_points(self, p0, p1):
        """(others, touched, points of the sweep outside the endpoint margins) for the motion p0 -> p1."""
        carried = self.state_at(self.frame_of(p0))
        others = [b for b in self.bodies if b != carried]
        touched = self._touched_links(p0, others) | self._touched_links(p1, others)
        pts, along = self.sweep(p0, p1)
        keep = (along >= self.margin) & (along <= along[-1] - self.margin)
        return others, touched, pts, pts[keep]

    def segment_collides(self, p0, p1, carried: int | None | str = "auto") -> bool:
        self.queries["segments"] += 1
        p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
        if self.skip_intended and self.intended_contact(p1):
            self.queries["intended_contact"] += 1
            return False
        others, touched, pts, inner = self._obstacle_points(p0, p1)
        if carried != "auto":
            others = [b for b in self.bodies if b != carried]
            touched = self._touched_links(p0, others) | self._touched_links(p1, others)
        # the table: only where the path itself goes below the lower endpoint / the table top
        floor_z = min(min(p0[2], p1[2]), 0.0) - self.table_tol
        if np.any(pts[:, 2] < floor_z) or any(self._hits(p, others, touched) for p in inner):
            self.queries["collisions"] += 1
            return True
        return False

    def _contacts(self, p, bodies, table_band: bool = True):
        pb.resetBasePositionAndOrientation(self.probe, list(map(float, p)), [0, 0, 0, 1], physicsClientId=self.c)
        for b in bodies:
            for pt in pb.getClosestPoints(self.probe, b, 0.0, physicsClientId=self.c):
                if not table_band or pt[6][2] >= self.table_tol:   # point on the body above the table-top band
                    yield b, pt[4]

    def _touched_links(self, p, bodies) -> set:
        return set(self._contacts(p, bodies, table_band=False))

    def _hits(self, p, bodies, ignore: set) -> bool:
        return any(c not in ignore for c in self._contacts(p, bodies))

    def obstacles(self, p0, p1) -> list[str]:
        """Names of the bodies (``name`` or ``name/link``) the sweep from p0 to p1 hits (diagnostics)."""
        p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
        names = {o.body: n for n, o in self.world.objects.items()}
        others, touched, _, inner = self._obstacle_points(p0, p1)
        out = []
        for p in inner:
            for b, link in self._contacts(p, others):
                n = names.get(b, str(b)) + ("" if link == -1 else f"/{link}")
                if (b, link) not in touched and n not in out:
                    out.append(n)
        return out

    def checkers(self) -> Checkers:
        return Checkers(ik_feasible=self.ik_feasible, segment_collides=self.segment_collides)


def scene_checkers(ep, **kw) -> Checkers:
    """Checkers for one episode against its rebuilt PyBullet scene (see the module docstring)."""
    return SceneChecker(ep, **kw).checkers()


__all__ = ["scene_checkers", "SceneChecker", "scene_env", "close_all", "RADIUS_M", "ENDPOINT_MARGIN_M"]
