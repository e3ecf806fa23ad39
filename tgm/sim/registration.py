"""gymnasium registration: every task is ``tgm/<CamelName>-v0`` (``stack_cups`` -> ``tgm/StackCups-v0``).

``gymnasium.make("tgm/StackCups-v0", perturbation="distractor")`` passes its keyword arguments to
``tgm.sim.env.TgmEnv``. Registering imports neither PyBullet nor a task module; ``import tgm.sim`` does it.
"""

from __future__ import annotations

from tgm.sim.tasks import TASK_NAMES

NAMESPACE = "tgm"
VERSION = 0


def env_id(task: str) -> str:
    """``stack_cups`` -> ``tgm/StackCups-v0``."""
    return f"{NAMESPACE}/{''.join(p.capitalize() for p in task.split('_'))}-v{VERSION}"


def register_envs() -> list[str]:
    """Register every task of ``TASK_NAMES`` (again is a no-op); returns the ids."""
    from gymnasium.envs.registration import register, registry

    ids = []
    for task in TASK_NAMES:
        i = env_id(task)
        if i not in registry:
            # no TimeLimit: the environment truncates itself after ``max_actions`` keyframe actions
            register(id=i, entry_point="tgm.sim.env:TgmEnv", kwargs={"task": task}, disable_env_checker=False)
        ids.append(i)
    return ids
