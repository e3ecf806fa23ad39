"""The task contract (Ravens-style: a task is scene setup, language, an oracle, and a success check).

A task builds its scene into a ``World`` from a seeded ``numpy.random.Generator`` and a variation index,
declares its objects' roles (``manipulated`` / ``receiver``, for COLOSSEUM's MO-* and RO-* factors), yields
the expert's keyframe actions one at a time (so the expert can look at the scene between keyframes), and
checks success in the spirit of RLBench's conditions.
"""

from __future__ import annotations

from typing import ClassVar, Iterator

import numpy as np

from tgm.core.action import Action
from tgm.core.geometry import down_quat
from tgm.sim.world import World, yaw_of


class Task:
    name: ClassVar[str] = ""
    n_variations: ClassVar[int] = 1
    # Perturbation factors that cannot apply to this task, with the reason (reported by `tgm tasks`).
    unsupported_factors: ClassVar[dict[str, str]] = {}
    # objects of one scene the instruction can name (``rename``): > 1 where the target is one of look-alikes
    namings: ClassVar[int] = 1

    def instructions(self, variation: int) -> list[str]:
        """Several paraphrases of the goal of ``variation``; the first is the canonical one."""
        raise NotImplementedError

    def build(self, world: World, rng: np.random.Generator, variation: int) -> None:
        raise NotImplementedError

    def rename(self, world: World, k: int) -> int | None:
        """After ``build``: make the scene's ``k``-th candidate (1 <= k < ``namings``) the object the instruction
        names, where it can be named unambiguously; returns the variation that now applies, or None."""
        return None

    def expert(self, world: World) -> Iterator[Action]:
        """Yield keyframe actions; the runner executes each before asking for the next."""
        raise NotImplementedError

    def success(self, world: World) -> bool:
        raise NotImplementedError

    def object_region(self, world: World, plan=None, margin_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """The box (lo, hi) every target of a sensible action lies in, for the failure analysis: by default the
        box around the scene's objects at the episode's start (``World.object_box``) and the expert's keyframe
        positions ``plan`` ([K, 3], where known), ``margin_m`` wider in x and y; a task may state its own."""
        lo, hi = world.object_box(margin_m)
        if plan is not None and len(plan):
            p = np.asarray(plan, float)[:, :3]
            m = np.array([margin_m, margin_m, 0.0])
            lo, hi = np.minimum(lo, p.min(0) - m), np.maximum(hi, p.max(0) + m)
        return lo, hi

    # --- helpers shared by tasks ------------------------------------------------------------------------
    @staticmethod
    def act(position, yaw: float = 0.0, open_: bool = True, ignore_collisions: bool = False,
            euler=None) -> Action:
        """A keyframe action with the gripper pointing down (or an explicit Euler orientation)."""
        from tgm.core.geometry import quat_to_euler

        e = tuple(euler) if euler is not None else quat_to_euler(down_quat(yaw))
        return Action(tuple(float(v) for v in position), tuple(float(v) for v in e), bool(open_),
                      bool(ignore_collisions))

    @staticmethod
    def sample_positions(rng: np.random.Generator, n: int, min_dist: float,
                         x_range=(-0.1, 0.25), y_range=(-0.25, 0.25), existing=(), max_tries: int = 2000):
        """Rejection-sample n table positions at least ``min_dist`` apart (and from ``existing``)."""
        pts = [np.asarray(p[:2], float) for p in existing]
        out = []
        for _ in range(max_tries):
            p = np.array([rng.uniform(*x_range), rng.uniform(*y_range)])
            if all(np.linalg.norm(p - q) >= min_dist for q in pts):
                pts.append(p)
                out.append(p)
                if len(out) == n:
                    return out
        raise RuntimeError(f"could not place {n} objects {min_dist} m apart")

    @staticmethod
    def grasp_yaw(quat) -> float:
        """Yaw for a top-down grasp aligned with a box's axes, folded into [-pi/4, pi/4]."""

        yaw = yaw_of(quat)
        return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)
