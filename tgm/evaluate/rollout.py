"""One closed-loop episode: reset the env on a test seed, let the policy act until success or the action limit,
and return a flat, JSON-serialisable episode record (optionally a PNG strip of the front camera).

Failure causes of an unsuccessful episode, in order of precedence:
  ik_failure    the action's pose was outside the workspace or IK could not reach it (the episode stops there)
  wrong_object  the gripper held an object the task does not want moved (a distractor, or a task's non-target)
  dropped       a held object left the closed gripper
  collision     the arm or hand hit the table, or an arm link hit an object
  timeout       the action limit was reached with none of the above
  sim_crash     an exception in the simulator or the policy (recorded by the suite runner after a retry)
  sim_hang      the episode ran past its wall-clock limit (``eval.episode_timeout_s``) and was killed
The counts of these events are kept in the record (``events``) even when the episode succeeds.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tgm.core.action import Action
from tgm.core.io import jsonable

FAILURE_CAUSES = ("ik_failure", "wrong_object", "dropped", "collision", "timeout", "sim_crash", "sim_hang")
# Panda link indices: 0-6 arm, 7 flange, 8 hand, 9-10 fingers, 11 grasp target
_TABLE_COLLISION_LINKS = frozenset(range(1, 9))
_OBJECT_COLLISION_LINKS = frozenset(range(1, 8))
_CONTACT_CHECK_EVERY = 8   # physics steps between collision checks


class CollisionMonitor:
    """A world step hook counting physics ticks in which the arm touches the table or an arm link an object."""

    def __init__(self, world):
        self.world = world
        self.table_hits = 0
        self.object_hits = 0
        self._tick = 0
        self._objects = {o.body for o in world.objects.values() if o.role != "static"}

    def __call__(self, world) -> None:
        import pybullet as pb

        self._tick += 1
        if self._tick % _CONTACT_CHECK_EVERY:
            return
        rid = world.robot.id
        if any(c[3] in _TABLE_COLLISION_LINKS
               for c in pb.getContactPoints(bodyA=rid, bodyB=world.table, physicsClientId=world.c)):
            self.table_hits += 1
        for body in self._objects:
            if any(c[3] in _OBJECT_COLLISION_LINKS
                   for c in pb.getContactPoints(bodyA=rid, bodyB=body, physicsClientId=world.c)):
                self.object_hits += 1
                break

    @property
    def collided(self) -> bool:
        return bool(self.table_hits or self.object_hits)


def is_wrong_object(task, world, name: str) -> bool:
    """Whether holding ``name`` is a wrong-object choice. A task may define ``is_wrong_object(world, name)``;
    otherwise distractors are wrong, and so are manipulated objects outside a task's ``targets`` list."""
    hook = getattr(task, "is_wrong_object", None)
    if callable(hook):
        return bool(hook(world, name))
    obj = world.objects.get(name)
    if obj is None:
        return False
    if obj.role == "distractor":
        return True
    targets = getattr(task, "targets", None)
    if obj.role == "manipulated" and isinstance(targets, (list, tuple, set)) and targets \
            and all(isinstance(t, str) for t in targets):
        return name not in targets
    return False


def proprio_observation(env) -> dict:
    """What a policy gets when cameras are not rendered: gripper and joint state, and the instruction."""
    robot = env.world.robot
    q, dq = robot.joint_state()
    pos, quat = robot.grasp_pose()
    return {"gripper_pose": np.concatenate([pos, quat]).astype(np.float32),
            "gripper_open": np.float32(robot.is_open), "joint_positions": q, "joint_velocities": dq,
            "instruction": env.instruction}


def _front_frame(obs: dict, camera: str) -> np.ndarray:
    names = list(obs.get("camera_names", []))
    idx = names.index(camera) if camera in names else 0
    return np.asarray(obs["rgb"][idx])


def write_strip(path: str | Path, frames: list[np.ndarray], header: str, captions: list[str]) -> Path:
    """Frames side by side (a 2-pixel gap), a caption under each and a header line on top, as one PNG."""
    import cv2

    from tgm.core.io import atomic_write_bytes

    h, w = frames[0].shape[:2]
    scale = max(1, 160 // max(h, w))
    tiles = []
    for f, cap in zip(frames, captions):
        tile = np.asarray(f, np.uint8)
        if scale > 1:
            tile = cv2.resize(tile, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        band = np.full((16, tile.shape[1], 3), 255, np.uint8)
        cv2.putText(band, cap[:28], (2, 12), cv2.FONT_HERSHEY_PLAIN, 0.8, (0, 0, 0), 1, cv2.LINE_AA)
        tile = np.concatenate([tile, band], 0)
        tiles.append(tile)
        tiles.append(np.full((tile.shape[0], 2, 3), 255, np.uint8))
    body = np.concatenate(tiles[:-1], 1)
    per_line = max(10, body.shape[1] // 8)
    lines = [header[i:i + per_line] for i in range(0, min(len(header), 4 * per_line), per_line)]
    head = np.full((4 + 14 * len(lines), body.shape[1], 3), 255, np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(head, line, (2, 13 + 14 * i), cv2.FONT_HERSHEY_PLAIN, 0.9, (0, 0, 0), 1, cv2.LINE_AA)
    img = np.concatenate([head, body], 0)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    path = Path(path)
    atomic_write_bytes(path, buf.tobytes())
    return path


def run_episode(env, policy, seed: int, *, max_actions: int = 25, render: bool = True,
                strip_path: str | Path | None = None, strip_camera: str = "front", meta: dict | None = None,
                expert_reference: bool | None = None) -> dict:
    """Run one episode of ``policy`` in ``env`` on ``seed``; returns the episode record.

    ``render``: render the cameras for every observation (a policy that reads pixels needs it; the oracle
    does not). A strip is rendered regardless: ``strip_path`` gets the front camera at reset and after every
    action, captioned with the action number and the gripper state. ``expert_reference``: replay the expert on
    the seed first, so each action record carries the expert's keyframe of its index (default: for policies
    that read observations, i.e. not the oracle, whose actions are the expert's).
    """
    from tgm.evaluate.actions import expert_plan

    t0, c0 = time.perf_counter(), time.process_time()
    env.max_actions = int(max_actions)
    if expert_reference is None:
        expert_reference = bool(getattr(policy, "needs_observation", True))
    plan = expert_plan(env, seed, max_actions) if expert_reference else None
    env.semantic = bool(getattr(policy, "needs_semantic", False))     # the label bits: diagnostics only
    observe = bool(render or strip_path is not None)
    if observe:
        obs, info = env.reset(seed=int(seed))
        obs = env.stack(obs)
    else:
        env.reset_state_only(seed)
        info, obs = env.info(), proprio_observation(env)
    instruction = info["instruction"]
    world = env.world
    region = getattr(env.task, "object_region", None)      # tasks outside tgm.sim.tasks may not define it
    box = region(world, plan) if callable(region) else world.object_box()
    monitor = CollisionMonitor(world)
    world.step_hooks.append(monitor)
    trace = _Trace(env, box, plan, monitor, strip_camera if strip_path is not None else None, obs)
    policy.reset({**info, "env": env, "seed": int(seed)})

    success, cause, n_actions = False, None, 0
    try:
        while n_actions < max_actions:
            action = policy.act(obs, instruction)
            if not isinstance(action, Action):
                action = Action.from_array(action)
            obs, _, terminated, truncated, step_info = env.step(action, observe=observe)
            n_actions += 1
            obs = env.stack(obs) if observe else proprio_observation(env)
            trace.add(action, step_info, obs, n_actions)
            if terminated:        # success, or a failure no later action can undo (an unreachable pose)
                success = bool(step_info["success"])
                cause = None if success else step_info.get("failure_cause")
                break
            if truncated:
                cause = step_info.get("failure_cause", "timeout")
                break
    finally:
        try:
            world.step_hooks.remove(monitor)
        except ValueError:
            pass
    cause = None if success else trace.cause(cause)
    actions = trace.actions
    record = {
        **(meta or {}), "failed_at": None if success else failure_index(cause, actions, is_wrong=lambda n:
                                                                        is_wrong_object(env.task, world, n)),
        "task": env.task_name, "variation": int(info["variation"]), "seed": int(seed),
        "perturbation": env.perturbation, "instruction": instruction, "success": bool(success),
        "n_actions": int(n_actions), "failure_cause": cause,
        "wall_time_s": round(time.perf_counter() - t0, 4),
        "cpu_time_s": round(time.process_time() - c0, 4), "rendered": observe,
        "events": {"ik_failures": trace.ik_failures, "dropped": sorted(set(trace.dropped)),
                   "wrong_object": sorted(trace.wrong),
                   "table_contacts": monitor.table_hits, "object_contacts": monitor.object_hits},
        "perturbation_log": jsonable(getattr(world.perturbation, "log", {}) or {}),
        "actions": actions, "expert_plan_length": None if plan is None else len(plan),
        "expert_plan": None if plan is None else [a[:3] for a in plan],
        "object_region": [[round(float(v), 4) for v in box[0]], [round(float(v), 4) for v in box[1]]],
    }
    if strip_path is not None:
        status = "success" if success else f"failed: {cause}"
        header = f"{env.task_name} [{env.perturbation or 'none'}] seed {seed}: '{instruction}' -> {status}"
        record["strip"] = str(write_strip(strip_path, trace.frames, header, trace.captions))
    return record


class _Trace:
    """What an episode did, action by action: the action records, drops, wrong grasps, IK failures, and the
    strip's frames when ``strip_camera`` is given."""

    def __init__(self, env, box, plan, monitor, strip_camera: str | None, obs):
        self.env, self.box, self.plan, self.monitor, self.strip_camera = env, box, plan, monitor, strip_camera
        self.dropped: list[str] = []
        self.wrong: set[str] = set()
        self.ik_failures = 0
        self.actions: list[dict] = []
        self.frames, self.captions = ([_front_frame(obs, strip_camera)], ["reset"]) if strip_camera else ([], [])

    def add(self, action, step_info: dict, obs, n_actions: int) -> None:
        from tgm.evaluate.actions import action_record

        world = self.env.world
        self.dropped += step_info.get("dropped", [])
        for name in world.grasped_objects():
            if is_wrong_object(self.env.task, world, name):
                self.wrong.add(name)
        if step_info["motion"].get("ik_failed"):
            self.ik_failures += 1
        self.actions.append(action_record(world, action, step_info["motion"], n_actions - 1, self.box, self.plan,
                                          probe=True))
        self.actions[-1].update(dropped=sorted(step_info.get("dropped", [])),
                                contacts=[self.monitor.table_hits, self.monitor.object_hits])
        if self.strip_camera:
            self.frames.append(_front_frame(obs, self.strip_camera))
            grip = "open" if action.gripper_open else "closed"
            self.captions.append(f"{n_actions}: {grip}{' OK' if step_info['success'] else ''}")

    def cause(self, cause: str | None) -> str:
        """A failed episode's cause: the IK failure as the env reported it, else what the trace saw."""
        if cause == "ik_failure":
            return cause
        if self.wrong:
            return "wrong_object"
        if self.dropped:
            return "dropped"
        return "collision" if self.monitor.collided else "timeout"


def failure_index(cause: str | None, actions: list[dict], is_wrong=None) -> int | None:
    """The index of the action at which an episode failed for ``cause``: the IK failure, the first action after
    which a wrong object was held, the first drop, the first contact; a timeout fails at its last action."""
    def first(pred):
        return next((a["index"] for a in actions if pred(a)), None)

    if not actions:
        return None
    found = None
    if cause == "ik_failure":
        found = first(lambda a: a["ik_failed"])
    elif cause == "wrong_object" and is_wrong is not None:
        found = first(lambda a: any(is_wrong(n) for n in a["held"]))
    elif cause == "dropped":
        found = first(lambda a: a.get("dropped"))
    elif cause == "collision":
        found = first(lambda a: any(a.get("contacts", [0, 0])))
    return actions[-1]["index"] if found is None else found


def crash_record(task: str, seed: int, perturbation: str | None, error: str, meta: dict | None = None,
                 wall_time_s: float = 0.0) -> dict:
    """The record of an episode that crashed the simulator (or the policy) on every attempt."""
    return {**(meta or {}), "task": task, "variation": None, "seed": int(seed), "perturbation": perturbation,
            "instruction": None, "success": False, "n_actions": 0, "failure_cause": "sim_crash",
            "wall_time_s": round(wall_time_s, 4), "rendered": None, "events": {}, "error": error[-2000:]}
