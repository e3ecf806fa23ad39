"""The simulator as a ``gymnasium.Env``: ``reset(*, seed=None, options=None) -> (obs, info)`` and
``step(keyframe_action) -> (obs, reward, terminated, truncated, info)``.

One step executes one 8D keyframe action (tgm.core.action: position, extrinsic xyz Euler angles, gripper open,
ignore collisions) through IK and the motion layer of ``tgm.sim.world``. The episode is a pure function of
(task, seed, perturbation): the layout and variation come from ``default_rng(seed)``, the perturbation from its
own stream, so a perturbed episode keeps the unperturbed episode's variation and instruction.

The observation is a ``Dict``: ``<camera>_rgb`` (H, W, 3) uint8 and ``<camera>_depth`` (H, W) metric float32 per
camera (RLBench's names), ``intrinsics`` (C, 3, 3) and camera-to-world ``extrinsics`` (C, 4, 4) in OpenCV axes in
camera order, ``gripper_pose`` (xyz + quaternion xyzw), ``gripper_open`` (1,), ``joint_positions`` and
``joint_velocities`` (9,), and the ``instruction`` (``Text``). ``stack_observation`` gives the stacked layout
the recorder and the policies use. Success ends an episode (``terminated``, reward 1); so does an IK failure
(``terminated``, reward 0, ``info["failure_cause"] = "ik_failure"``); running out of actions is ``truncated``.
Every task is registered as ``tgm/<CamelName>-v0`` (``tgm.sim.registration``).
"""

from __future__ import annotations

import string
import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tgm.core.action import ACTION_DIM, Action
from tgm.sim.tasks import get_task
from tgm.sim.world import WORKSPACE, World

N_JOINTS = 9            # 7 arm joints and 2 fingers (tgm.sim.robot.ARM_JOINTS + FINGER_JOINTS)
INSTRUCTION_CHARSET = string.ascii_letters + string.digits + string.punctuation + " "
INSTRUCTION_MAX_LENGTH = 256


class ResetNeededError(gym.error.ResetNeeded, RuntimeError):
    """``step`` or ``render`` before ``reset``."""


class NoSuchNaming(ValueError):
    """``reset(options={"named": k})`` on a scene whose ``k``-th candidate cannot be named (``Task.rename``)."""


def observation_space(camera_names, image_size: int) -> spaces.Dict:
    """The ``Dict`` observation space of an environment with these cameras and square image size."""
    n, s = len(camera_names), int(image_size)
    inf = np.inf
    cams = {}
    for name in camera_names:
        cams[f"{name}_rgb"] = spaces.Box(0, 255, (s, s, 3), np.uint8)
        cams[f"{name}_depth"] = spaces.Box(0.0, inf, (s, s), np.float32)
        cams[f"{name}_robot"] = spaces.Box(0, 1, (s, s), np.uint8)     # the robot's pixels (RLBench's masks)
    return spaces.Dict({
        **cams,
        "intrinsics": spaces.Box(-inf, inf, (n, 3, 3), np.float32),
        "extrinsics": spaces.Box(-inf, inf, (n, 4, 4), np.float32),
        "gripper_pose": spaces.Box(-inf, inf, (7,), np.float32),
        "gripper_open": spaces.Box(0.0, 1.0, (1,), np.float32),
        "joint_positions": spaces.Box(-inf, inf, (N_JOINTS,), np.float32),
        "joint_velocities": spaces.Box(-inf, inf, (N_JOINTS,), np.float32),
        "instruction": spaces.Text(INSTRUCTION_MAX_LENGTH, charset=INSTRUCTION_CHARSET),
    })


def action_space() -> spaces.Box:
    """The 8-D keyframe action: position in the reachable workspace (m), Euler angles (rad), gripper open and
    ignore collisions (> 0.5 = true)."""
    lo, hi = np.asarray(WORKSPACE[0]), np.asarray(WORKSPACE[1])
    low = np.concatenate([lo, [-np.pi] * 3, [0.0, 0.0]]).astype(np.float32)
    high = np.concatenate([hi, [np.pi] * 3, [1.0, 1.0]]).astype(np.float32)
    assert low.shape == (ACTION_DIM,)
    return spaces.Box(low, high, dtype=np.float32)


def gym_observation(stacked: dict, instruction: str) -> dict:
    """``World.observe``'s stacked arrays -> the ``observation_space`` dict (per-camera images)."""
    out = {}
    for i, name in enumerate(stacked["camera_names"]):
        out[f"{name}_rgb"] = np.ascontiguousarray(stacked["rgb"][i])
        out[f"{name}_depth"] = np.ascontiguousarray(stacked["depth"][i], dtype=np.float32)
        out[f"{name}_robot"] = np.ascontiguousarray(stacked["robot"][i], dtype=np.uint8)
        if "semantic" in stacked:
            out[f"{name}_semantic"] = np.ascontiguousarray(stacked["semantic"][i], dtype=np.uint8)
    out["intrinsics"] = np.asarray(stacked["intrinsics"], np.float32)
    out["extrinsics"] = np.asarray(stacked["extrinsics"], np.float32)
    out["gripper_pose"] = np.asarray(stacked["gripper_pose"], np.float32)
    out["gripper_open"] = np.asarray([stacked["gripper_open"]], np.float32)
    out["joint_positions"] = np.asarray(stacked["joint_positions"], np.float32)
    out["joint_velocities"] = np.asarray(stacked["joint_velocities"], np.float32)
    out["instruction"] = str(instruction)
    return out


def stack_observation(obs: dict, camera_names) -> dict:
    """A ``gym_observation`` dict -> the stacked layout (``rgb`` [C,H,W,3], ``depth`` and ``robot`` [C,H,W],
    ``camera_names``, scalar ``gripper_open``) that the episode recorder and the policies read."""
    names = list(camera_names)
    out = {"rgb": np.stack([obs[f"{n}_rgb"] for n in names]), "depth": np.stack([obs[f"{n}_depth"] for n in names]),
           "robot": np.stack([obs[f"{n}_robot"] for n in names]),
           "intrinsics": obs["intrinsics"], "extrinsics": obs["extrinsics"], "camera_names": names,
           "gripper_pose": obs["gripper_pose"], "gripper_open": np.float32(obs["gripper_open"][0]),
           "joint_positions": obs["joint_positions"], "joint_velocities": obs["joint_velocities"],
           "instruction": obs["instruction"]}
    if f"{names[0]}_semantic" in obs:
        out["semantic"] = np.stack([obs[f"{n}_semantic"] for n in names])
    return out


class TgmEnv(gym.Env):
    """One task (optionally under a COLOSSEUM perturbation factor) as a gymnasium environment."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, task: str, image_size: int = 128, cameras=None, perturbation: str | None = None,
                 max_actions: int = 25, control_hz: float = 5.0, physics_hz: float = 240.0,
                 ik_iterations: int = 100, world: World | None = None, render_mode: str | None = None,
                 render_camera: str = "front"):
        from tgm.sim import perturb
        from tgm.sim.cameras import CAMERA_NAMES

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}; valid: {self.metadata['render_modes']}")
        self.task_name = task
        self.task = get_task(task)
        self.perturbation = perturb.check_factor(perturbation) if perturbation else None
        self.max_actions = max_actions
        self.world = world or World(image_size, cameras or CAMERA_NAMES, control_hz, physics_hz, ik_iterations)
        self.render_mode = render_mode
        self.render_camera = render_camera
        self.observation_space = observation_space(self.world.camera_names, self.world.image_size)
        self.action_space = action_space()
        self.seed: int | None = None
        self.named = 0
        self.n_actions = 0
        # observations also carry ``<camera>_semantic``, the label bits (World.observe's ``semantic``): privileged,
        # for diagnostics only (model.color_grounding_oracle); not part of observation_space
        self.semantic = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Build the episode of ``seed`` (without a seed: one drawn from the environment's generator, itself
        seeded by the last explicit seed). ``options={"named": k}``: the seed's scene with its ``k``-th candidate
        named instead (``Task.rename``; unperturbed only), as demos recorded with ``demos.name_each``."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        self.reset_state_only(seed, int((options or {}).get("named", 0)))
        return self.observe(), self.info()

    def reset_state_only(self, seed: int, named: int = 0) -> None:
        """Build the episode's scene without rendering an observation."""
        from tgm.sim import perturb

        self.seed, self.named = int(seed), int(named)
        rng = np.random.default_rng(self.seed)
        self.variation = int(rng.integers(self.task.n_variations))     # = seed_variation(task, seed)
        self.instructions = self.task.instructions(self.variation)
        template = int(rng.integers(len(self.instructions)))
        self.instruction = self.instructions[template]
        pstate = perturb.sample(self.perturbation, self.seed, self.task) if self.perturbation else None
        self.world.reset(pstate)
        self.task.build(self.world, rng, self.variation)
        if self.named:
            v = None if self.perturbation else self.task.rename(self.world, self.named)
            if v is None:
                raise NoSuchNaming(f"{self.task_name} seed {seed}: no candidate {self.named} to name"
                                   + (" (unperturbed scenes only)" if self.perturbation else ""))
            self.variation, self.instructions = v, self.task.instructions(v)
            self.instruction = self.instructions[template]
        if pstate is not None:
            pstate.apply(self.world)
        self.world.settle(0.25)
        self.n_actions = 0

    def info(self) -> dict:
        return {"task": self.task_name, "seed": self.seed, "named": self.named, "variation": self.variation,
                "instruction": self.instruction, "instructions": list(self.instructions),
                "perturbation": self.perturbation, "n_actions": self.n_actions}

    def observe(self) -> dict:
        """Render every camera: an element of ``observation_space``."""
        return gym_observation(self.world.observe(semantic=self.semantic), self.instruction)

    def stack(self, obs: dict) -> dict:
        """``stack_observation`` with this environment's cameras."""
        return stack_observation(obs, self.world.camera_names)

    def render(self):
        """``rgb_array``: the ``render_camera`` image (H, W, 3) uint8 of the current scene."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; make the env with render_mode='rgb_array'")
            return None
        if self.seed is None:
            raise ResetNeededError("call reset() before render()")
        from tgm.sim import cameras as cams

        if self.render_camera == "wrist":
            pose = cams.wrist_pose(*self.world.robot.link_pose(8))
        else:
            pose = self.world.camera_poses[self.render_camera]
        rgb, _, _, _ = cams.render(self.world.c, pose, self.world.image_size, light_color=self.world.light_color)
        return np.ascontiguousarray(rgb)

    def step(self, action, observe: bool = True):
        """Execute one keyframe action. Returns obs, reward, terminated, truncated, info (with
        ``failure_cause`` once the episode ends unsuccessfully). ``observe=False`` skips rendering (obs None)."""
        if self.seed is None:
            raise ResetNeededError("call reset() before step()")
        a = action if isinstance(action, Action) else Action.from_array(action)
        grasped_before = set(self.world.grasped_objects())
        t0 = time.perf_counter()
        result = self.world.execute(a)
        self.n_actions += 1
        success = bool(self.task.success(self.world))
        info = self.info()
        # the info is a function of (seed, actions) alone (gymnasium's determinism check); wall time is kept aside
        self.last_step_seconds = time.perf_counter() - t0
        info["motion"] = {"reached": result.reached, "error_m": result.position_error_m,
                          "ik_failed": result.ik_failed}
        terminated = success
        truncated = False
        if not success:
            if result.ik_failed:          # the episode failed: no later action can undo an unreachable pose
                terminated, info["failure_cause"] = True, "ik_failure"
            elif self.n_actions >= self.max_actions:
                truncated, info["failure_cause"] = True, "timeout"
            # an object that was held and is no longer held although the gripper stayed closed was dropped
            if not (terminated or truncated) and not a.gripper_open:
                dropped = grasped_before - set(self.world.grasped_objects())
                if dropped:
                    info["dropped"] = sorted(dropped)
        info["success"] = success
        obs = self.observe() if observe else None
        return obs, float(success), terminated, truncated, info

    def expert_actions(self):
        """The scripted expert's keyframe actions for the current episode (a generator: it reads the scene
        between keyframes, so drive it by executing each action before asking for the next)."""
        return self.task.expert(self.world)

    def close(self) -> None:
        self.world.close()


def env_options(sim) -> dict:
    """``TgmEnv`` keyword arguments configured by a ``tgm.config.SimConfig``: every environment of a run is built
    with the same image size, cameras, control and physics rates and IK iterations."""
    return {"image_size": int(sim.image_size), "cameras": list(sim.cameras), "control_hz": float(sim.control_hz),
            "physics_hz": float(sim.physics_hz), "ik_iterations": int(sim.ik_iterations)}


def seed_variation(task, seed: int) -> int:
    """The variation an episode on ``seed`` gets (the first draw of the seed's generator in ``reset``), without
    building the scene. ``task``: a Task or its name."""
    if isinstance(task, str):
        from tgm.sim.tasks import get_task

        task = get_task(task)
    return int(np.random.default_rng(int(seed)).integers(task.n_variations))
