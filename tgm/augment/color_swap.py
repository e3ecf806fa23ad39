"""Colour grounding: the colour swap and the colour distractor, for instructions that name an object by colour.

Colour swap: the object the instruction names by colour takes another palette colour, and the instruction
names the new one (the target, the scene and every other colour stay).

A task that names an object by colour (stack_cups: "stack the cups on the red one") gives a few demos per
colour; the swap shows the same scene with any of the palette's colours named, so the colour word has to be read
rather than the layout remembered. The named object's points are the replay's semantic mask (PyBullet's
segmentation, recorded with the demos); the new colour is none of the scene's other objects' colours, so the
instruction stays unambiguous. The renderer shades a colour by a factor per pixel (rgb = albedo x shade, no
specular term): the swap keeps each point's shade; a black object has none to keep and gets ``BLACK_SHADE``.

A swap keeps each scene's target where it was, so a policy that reads only the layout still fits it. The colour
distractor adds what the layout cannot answer: where the next action places what the gripper holds onto the
named object, a scene of the same task with another object named (and none of the named colour) is concatenated
without targets, as cross-task mixup concatenates other tasks' scenes; two such objects stand in the cloud and
only the colour word tells which one is meant.
"""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from tgm.augment.mixup import robot_bits
from tgm.core.types import MASK_NAMED
from tgm.sim.colors import COLOR_NAMES, COLORS

BLACK_SHADE = 0.68   # the renderer's median shade on the named cups (docs/decisions.md, "Colour swap")


@lru_cache(maxsize=4096)   # asked per sample and per pool member at every training step
def named_color(instruction: str) -> str | None:
    """The palette colour an instruction names, if it names exactly one."""
    words = set(re.findall(r"[a-z]+", instruction.lower()))
    found = [c for c in COLOR_NAMES if c in words]
    return found[0] if len(found) == 1 else None


def recolor(rgb: np.ndarray, mask: np.ndarray, old: str, new: str) -> np.ndarray:
    """``rgb`` uint8 [N, 3] with the points in ``mask`` turned from palette colour ``old`` to ``new``, shade kept."""
    a, b = np.asarray(COLORS[old], np.float64), np.asarray(COLORS[new], np.float64)
    px = rgb[mask].astype(np.float64) / 255.0
    shade = px @ a / (a @ a) if a @ a > 0.05 else np.full(len(px), BLACK_SHADE)
    out = np.array(rgb, np.uint8, copy=True)
    out[mask] = np.clip(np.round(shade[:, None] * b * 255.0), 0, 255).astype(np.uint8)
    return out


def color_swap(sample: dict, rng: np.random.Generator, prob: float, embedding: dict) -> dict:
    """With probability ``prob``, the swapped sample (``embedding``: instruction -> its features; an instruction
    outside it, a sample without a mask or an instruction naming no single colour is left as it is). Draws
    nothing when ``prob`` is 0, so switching the swap off leaves every other draw of the step unchanged."""
    if prob <= 0 or rng.random() >= prob:
        return sample
    mask = None if sample.get("semantic") is None else (np.asarray(sample["semantic"]) & MASK_NAMED) > 0
    old = named_color(sample["instruction"])
    if mask is None or old is None or not np.any(mask):
        return sample
    banned = set(sample.get("scene_colors") or []) | {old}
    choices = [c for c in COLOR_NAMES if c not in banned]
    new = choices[int(rng.integers(len(choices)))]
    text = re.sub(rf"\b{old}\b", new, sample["instruction"])
    if text not in embedding:
        return sample
    out = dict(sample)
    out.update(rgb=recolor(np.asarray(sample["rgb"], np.uint8), mask, old, new),
               instruction=text, embedding=embedding[text], color_swap=(old, new))
    return out


def color_distractor(sample: dict, rng: np.random.Generator, prob: float, pool) -> dict:
    """With probability ``prob``, for a sample whose gripper is closed and whose instruction names one colour:
    ``sample`` with a partner of the same task from ``pool`` (a ``MixupPool``) concatenated, whose instruction
    names another colour and whose scene has none of this one (no target on it, no mask). Draws nothing at 0."""
    if prob <= 0 or rng.random() >= prob:
        return sample
    color = named_color(sample["instruction"])
    if color is None or float(sample.get("gripper_open", 1.0)) > 0.5 or sample.get("semantic") is None:
        return sample
    idx = [i for i in pool.by_task.get(str(sample.get("task", "")), [])
           if (c := named_color(pool.samples[i]["instruction"])) not in (None, color)
           and color not in (pool.samples[i].get("scene_colors") or [])]
    if not idx:
        return sample
    other = pool.samples[int(idx[int(rng.integers(len(idx)))])]
    out = dict(sample)
    n = len(np.asarray(other["points"]).reshape(-1, 3))
    out.update(points=np.concatenate([np.asarray(sample["points"], np.float32).reshape(-1, 3),
                                      np.asarray(other["points"], np.float32).reshape(-1, 3)]),
               rgb=np.concatenate([np.asarray(sample["rgb"], np.uint8).reshape(-1, 3),
                                   np.asarray(other["rgb"], np.uint8).reshape(-1, 3)]),
               semantic=np.concatenate([np.asarray(sample["semantic"], np.uint8), robot_bits(other)]),
               color_distractor=named_color(other["instruction"]))
    return out
