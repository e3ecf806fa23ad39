"""COLOSSEUM's perturbation factors (Pumacay et al., 2024), applied to our PyBullet scenes.

Ranges follow COLOSSEUM where it publishes them: object size scale 0.75-1.25, camera position within 0.1 m and
orientation within 0.05 rad, two distractor objects, light colour RGB in [0, 0.5], table colour RGB in
[0.25, 1]. Textures are generated procedurally (no downloads). Objects whose colour the instruction names
(``Obj.semantic_color``) keep their colour under the colour factors, and recolouring never uses a colour that
the instruction relies on; textures modulate brightness only, so a red block stays red.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from tgm.core.io import atomic_write_bytes, cache_dir
from tgm.sim.colors import COLOR_NAMES, COLORS

FACTORS = {
    "mo_color": "MO-COLOR", "ro_color": "RO-COLOR", "mo_texture": "MO-TEXTURE", "ro_texture": "RO-TEXTURE",
    "mo_size": "MO-SIZE", "ro_size": "RO-SIZE", "light_color": "Light Color", "table_color": "Table Color",
    "table_texture": "Table Texture", "distractor": "Distractor", "background_texture": "Background Texture",
    "camera_pose": "Camera Pose", "all_factors": "All Perturbations",
}
SINGLE_FACTORS = [f for f in FACTORS if f != "all_factors"]
SIZE_RANGE = (0.75, 1.25)
CAMERA_POS_M = 0.1
CAMERA_ROT_RAD = 0.05
LIGHT_RGB = (0.0, 0.5)
TABLE_RGB = (0.25, 1.0)
N_DISTRACTORS = 2


class UnknownPerturbationError(ValueError):
    pass


def check_factor(name: str) -> str:
    key = name.strip().lower().replace("-", "_").replace(" ", "_")
    aliases = {"all": "all_factors", "all_perturbations": "all_factors", "background": "background_texture"}
    key = aliases.get(key, key)
    if key not in FACTORS:
        raise UnknownPerturbationError(f"unknown perturbation {name!r}; valid: {list(FACTORS)}")
    return key


def texture_path(seed: int) -> str:
    """A procedural 64x64 texture (checker, stripes, dots or noise) cached as PNG; values in [0.45, 1]
    so it modulates an object's colour rather than replacing it."""
    import cv2

    path = cache_dir("textures") / f"tex_{seed % 64:02d}.png"
    if path.exists():
        return str(path)
    rng = np.random.default_rng(seed % 64)
    n = 64
    yy, xx = np.mgrid[0:n, 0:n]
    kind = (seed % 64) % 4
    period = int(rng.integers(4, 16))
    if kind == 0:
        mask = ((xx // period + yy // period) % 2).astype(float)
    elif kind == 1:
        mask = ((xx + yy) // period % 2).astype(float)
    elif kind == 2:
        mask = (((xx % period) - period / 2) ** 2 + ((yy % period) - period / 2) ** 2 < (period / 3) ** 2) * 1.0
    else:
        mask = cv2.resize(rng.random((8, 8)), (n, n), interpolation=cv2.INTER_LINEAR)
    tint = rng.uniform(0.75, 1.0, size=3)
    img = (0.45 + 0.55 * mask)[..., None] * tint
    atomic_write_bytes(path, cv2.imencode(".png", (img * 255).astype(np.uint8))[1].tobytes())
    return str(path)


@dataclass
class PerturbationState:
    """The sampled values of the active factors; ``scale_for`` is read while a task builds, ``apply`` after."""
    factor: str
    seed: int
    active: set = field(default_factory=set)
    sizes: dict = field(default_factory=dict)       # role -> scale
    log: dict = field(default_factory=dict)         # what was changed (for episode records)

    def scale_for(self, role: str | None) -> float:
        return float(self.sizes.get(role, 1.0))

    def apply(self, world) -> None:
        rng = np.random.default_rng([self.seed, 7919, sorted(FACTORS).index(self.factor)])
        semantic = {tuple(o.color) for o in world.objects.values() if o.semantic_color}
        palette = [c for c in COLOR_NAMES if tuple(COLORS[c]) not in semantic]
        for role, f_color, f_tex in (("manipulated", "mo_color", "mo_texture"),
                                     ("receiver", "ro_color", "ro_texture")):
            objs = [o for o in world.objects.values() if o.role == role]
            if f_color in self.active:
                for o in objs:
                    if not o.semantic_color:
                        choices = [c for c in palette if tuple(COLORS[c]) != tuple(o.color)]
                        c = choices[int(rng.integers(len(choices)))]
                        world.set_color(o, COLORS[c])
                        self.log.setdefault(f_color, {})[o.name] = c
            if f_tex in self.active:
                for o in objs:
                    tex = pb.loadTexture(texture_path(int(rng.integers(1 << 30))), physicsClientId=world.c)
                    world.set_color(o, o.color, texture_id=tex)
                    self.log.setdefault(f_tex, []).append(o.name)
        if "table_color" in self.active:
            c = rng.uniform(*TABLE_RGB, size=3)
            pb.changeVisualShape(world.table, -1, rgbaColor=[*c, 1], physicsClientId=world.c)
            self.log["table_color"] = c.round(3).tolist()
        if "table_texture" in self.active:
            tex = pb.loadTexture(texture_path(int(rng.integers(1 << 30))), physicsClientId=world.c)
            pb.changeVisualShape(world.table, -1, textureUniqueId=tex, physicsClientId=world.c)
            self.log["table_texture"] = True
        if "background_texture" in self.active:
            tex = pb.loadTexture(texture_path(int(rng.integers(1 << 30))), physicsClientId=world.c)
            pb.changeVisualShape(world.floor, -1, textureUniqueId=tex, rgbaColor=[*rng.uniform(0.3, 1.0, 3), 1],
                                 physicsClientId=world.c)
            self.log["background_texture"] = True
        if "light_color" in self.active:
            world.light_color = rng.uniform(*LIGHT_RGB, size=3)
            self.log["light_color"] = world.light_color.round(3).tolist()
        if "camera_pose" in self.active:
            for name, pose in world.camera_poses.items():
                offset = rng.uniform(-CAMERA_POS_M, CAMERA_POS_M, size=3) / np.sqrt(3)
                eye = pose.eye + offset
                d = pose.target - pose.eye
                axis = rng.normal(size=3)
                axis /= np.linalg.norm(axis)
                ang = rng.uniform(-CAMERA_ROT_RAD, CAMERA_ROT_RAD)
                d_rot = (d * np.cos(ang) + np.cross(axis, d) * np.sin(ang)
                         + axis * np.dot(axis, d) * (1 - np.cos(ang)))
                pose.eye, pose.target = eye, eye + d_rot
                self.log.setdefault("camera_pose", {})[name] = offset.round(3).tolist()
        if "distractor" in self.active:
            self._add_distractors(world, rng, palette)

    def _add_distractors(self, world, rng, palette) -> None:
        # keep clear of every object's footprint (its bounding box over all links), not only of its centre:
        # large receivers (a grill, a sorter, a cabinet) would otherwise get distractors on top of them
        boxes = []
        for o in world.objects.values():
            n = pb.getNumJoints(o.body, physicsClientId=world.c)
            for link in range(-1, n):
                lo, hi = pb.getAABB(o.body, link, physicsClientId=world.c)
                boxes.append((np.asarray(lo[:2]) - 0.06, np.asarray(hi[:2]) + 0.06))
        existing = [np.array([-0.2, 0.0])]  # keep the space in front of the robot free
        placed = 0
        for _ in range(400):
            if placed == N_DISTRACTORS:
                break
            p = np.array([rng.uniform(-0.12, 0.28), rng.uniform(-0.3, 0.3)])
            if any(np.all(p >= lo) and np.all(p <= hi) for lo, hi in boxes):
                continue
            if any(np.linalg.norm(p - q) < 0.1 for q in existing):
                continue
            c = COLORS[palette[int(rng.integers(len(palette)))]]
            size = rng.uniform(0.015, 0.03)
            name = f"distractor_{placed}"
            if rng.random() < 0.5:
                world.add_box(name, (size, size * rng.uniform(0.7, 1.3), size), (*p, size), c, mass=0.05,
                              role="distractor", scalable=False)
            else:
                world.add_cylinder(name, size, size * 1.2, (*p, size * 1.2), c, mass=0.05, role="distractor",
                                   scalable=False)
            existing.append(p)
            placed += 1
        self.log["distractor"] = placed


def sample(factor: str, seed: int, task=None) -> PerturbationState:
    factor = check_factor(factor)
    active = set(SINGLE_FACTORS) if factor == "all_factors" else {factor}
    if task is not None:
        active -= set(getattr(task, "unsupported_factors", {}))
    rng = np.random.default_rng([seed, 104729, sorted(FACTORS).index(factor)])
    state = PerturbationState(factor, seed, active)
    for role, f in (("manipulated", "mo_size"), ("receiver", "ro_size")):
        if f in active:
            state.sizes[role] = float(rng.uniform(*SIZE_RANGE))
            state.log[f] = round(state.sizes[role], 3)
    return state
