"""A gymnasium-style environment: ``reset(seed)`` and ``step(keyframe_action)``.

One step executes one 8D keyframe action (tgm.core.action) through IK and the motion layer of
``tgm.sim.world``. The episode is a pure function of (task, seed, perturbation): the layout and variation
come from ``default_rng(seed)``, the perturbation from its own stream, so a perturbed episode keeps the
unperturbed episode's variation and instruction.
"""

from __future__ import annotations

import time

import numpy as np

from tgm.core.action import Action
from tgm.sim.tasks import get_task
from tgm.sim.world import World


class TgmEnv:
    def __init__(self, task: str, image_size: int = 128, cameras=None, perturbation: str | None = None,
                 max_actions: int = 25, control_hz: float = 5.0, physics_hz: float = 240.0,
                 ik_iterations: int = 100, world: World | None = None):
        from tgm.sim import perturb
        from tgm.sim.cameras import CAMERA_NAMES

        self.task_name = task
        self.task = get_task(task)
        self.perturbation = perturb.check_factor(perturbation) if perturbation else None
        self.max_actions = max_actions
        self.world = world or World(image_size, cameras or CAMERA_NAMES, control_hz, physics_hz, ik_iterations)
        self.seed: int | None = None
        self.n_actions = 0

    def reset(self, seed: int):
        self.reset_state_only(seed)
        return self.observe(), self.info()

    def reset_state_only(self, seed: int) -> None:
        """Build the episode's scene without rendering an observation."""
        from tgm.sim import perturb

        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        self.variation = int(rng.integers(self.task.n_variations))     # = seed_variation(task, seed)
        self.instructions = self.task.instructions(self.variation)
        self.instruction = self.instructions[int(rng.integers(len(self.instructions)))]
        pstate = perturb.sample(self.perturbation, self.seed, self.task) if self.perturbation else None
        self.world.reset(pstate)
        self.task.build(self.world, rng, self.variation)
        if pstate is not None:
            pstate.apply(self.world)
        self.world.settle(0.25)
        self.n_actions = 0

    def info(self) -> dict:
        return {"task": self.task_name, "seed": self.seed, "variation": self.variation,
                "instruction": self.instruction, "instructions": list(self.instructions),
                "perturbation": self.perturbation, "n_actions": self.n_actions}

    def observe(self) -> dict:
        obs = self.world.observe()
        obs["instruction"] = self.instruction
        return obs

    def step(self, action, observe: bool = True):
        """Execute one keyframe action. Returns obs, reward, terminated, truncated, info (with
        ``failure_cause`` once the episode ends unsuccessfully)."""
        if self.seed is None:
            raise RuntimeError("call reset(seed) before step()")
        a = action if isinstance(action, Action) else Action.from_array(action)
        grasped_before = set(self.world.grasped_objects())
        t0 = time.perf_counter()
        result = self.world.execute(a)
        self.n_actions += 1
        success = bool(self.task.success(self.world))
        info = self.info()
        info["motion"] = {"reached": result.reached, "error_m": result.position_error_m,
                          "ik_failed": result.ik_failed, "seconds": time.perf_counter() - t0}
        terminated = success
        truncated = False
        if not success:
            if result.ik_failed:
                truncated, info["failure_cause"] = True, "ik_failure"
            elif self.n_actions >= self.max_actions:
                truncated, info["failure_cause"] = True, "timeout"
            # an object that was held and is no longer held although the gripper stayed closed was dropped
            if not truncated and not a.gripper_open:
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
