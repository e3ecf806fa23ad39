"""stack_blocks: stack N blocks of the named colour on the target (several blocks are valid: multi-target)."""

from __future__ import annotations

import numpy as np

from tgm.sim.colors import COLOR_NAMES, COLORS
from tgm.sim.tasks.base import Task

BLOCK_HALF = 0.0225
PLATE_HALF = (0.05, 0.05, 0.002)
COUNTS = (2, 3)
N_TARGET_COLOUR = 3
N_OTHER = 2


class StackBlocks(Task):
    name = "stack_blocks"
    n_variations = len(COLOR_NAMES) * len(COUNTS)

    def _decode(self, variation: int) -> tuple[str, int]:
        return COLOR_NAMES[variation % len(COLOR_NAMES)], COUNTS[variation // len(COLOR_NAMES)]

    def instructions(self, variation: int) -> list[str]:
        color, n = self._decode(variation)
        return [f"stack {n} {color} blocks", f"place {n} of the {color} cubes on top of each other",
                f"build a tower using {n} {color} blocks", f"pick up and set down {n} {color} blocks on top of each other"]

    def build(self, world, rng, variation):
        color, self.count = self._decode(variation)
        others = [c for c in COLOR_NAMES if c != color]
        other = others[rng.integers(len(others))]
        plate_color = [c for c in others if c != other][rng.integers(len(others) - 1)]
        spots = self.sample_positions(rng, 1 + N_TARGET_COLOUR + N_OTHER, 0.1)
        self.plate = world.add_box("target_plate", PLATE_HALF, (*spots[0], PLATE_HALF[2]), COLORS[plate_color],
                                   mass=0.0, role="receiver")
        self.targets, self.others = [], []
        for i, p in enumerate(spots[1:]):
            is_target = i < N_TARGET_COLOUR
            c = color if is_target else other
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
            import pybullet as pb
            obj = world.add_box(f"block_{i}", (BLOCK_HALF,) * 3, (*p, BLOCK_HALF), COLORS[c], mass=0.05,
                                orientation=pb.getQuaternionFromEuler([0, 0, yaw]), role="manipulated",
                                semantic_color=is_target)
            (self.targets if is_target else self.others).append(obj.name)

    def expert(self, world):
        plate_pos, _ = world.pose(self.plate.name)
        plate_top = self.plate.size[2] * 2
        remaining = list(self.targets)
        level = plate_top
        for _ in range(self.count):
            # nearest remaining target-colour block to the plate: any of them is a valid choice
            remaining.sort(key=lambda n: np.linalg.norm(world.pose(n)[0][:2] - plate_pos[:2]))
            name = remaining.pop(0)
            half = world.objects[name].size[0]
            pos, quat = world.pose(name)
            yaw = self.grasp_yaw(quat)
            yield self.act((pos[0], pos[1], pos[2]), yaw, open_=False)
            yield self.act((plate_pos[0], plate_pos[1], level + half + 0.008), 0.0, open_=True)
            level += 2 * half
        yield self.act((plate_pos[0], plate_pos[1], level + 0.08), 0.0, open_=True)

    def success(self, world):
        plate_pos, _ = world.pose(self.plate.name)
        stacked = 0
        for n in self.targets:
            p, _ = world.pose(n)
            if np.linalg.norm(p[:2] - plate_pos[:2]) < 0.04 and p[2] > self.plate.size[2] * 2:
                stacked += 1
        return stacked >= self.count and not world.grasped_objects()
