"""Planning an evaluation: the suites and their perturbation settings, the episode specs, and strip selection.

RLBench-style: per task, ``episodes`` episodes on test seeds (``tgm.sim.seeds.test_seed(repeat, episode)``,
disjoint from training and validation seeds), repeated ``repeats`` times with different seeds; ``split="val"``
draws validation seeds (``val_seed``) instead, for recipe choices, and ``split="train"`` the demos' own seeds.
COLOSSEUM-style: the same per
perturbation setting ('none', the 12 factors, 'all_factors'); a perturbed episode keeps the seed, layout,
variation and instruction of the unperturbed one. (task, factor) pairs in a task's ``unsupported_factors`` are
skipped and reported. An episode is keyed by (suite, task, setting, repeat, seed) (``record_key``).
"""

from __future__ import annotations

SUITES = ("rlbench", "colosseum")
NONE = "none"


class EvaluationError(ValueError):
    """A bad evaluation request (phrased for the person who typed it)."""


def colosseum_settings() -> list[str]:
    from tgm.sim.perturb import FACTORS

    return [NONE, *FACTORS]      # FACTORS lists the 12 single factors, then all_factors


def resolve_settings(suite: str, perturbations=None) -> list[str]:
    from tgm.sim.perturb import check_factor

    if suite not in SUITES:
        raise EvaluationError(f"unknown suite {suite!r}; valid: {list(SUITES)}")
    if not perturbations:
        return [NONE] if suite == "rlbench" else colosseum_settings()
    out = []
    for p in perturbations:
        key = NONE if str(p).lower() in (NONE, "no_perturbation", "") else check_factor(str(p))
        if key not in out:
            out.append(key)
    return out


def check_split(split: str) -> str:
    """``split`` if it names a seed range (train, val, test), else an ``EvaluationError`` listing them."""
    from tgm.sim.seeds import SPLITS

    if split not in SPLITS:
        raise EvaluationError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    return split


def plan_episodes(suite: str, tasks, settings, episodes: int, repeats: int, split: str = "test",
                  train_first_seed: int = 0) -> tuple[list[dict], list[dict]]:
    """(episode specs, skipped (task, setting) pairs with reasons). ``split="test"`` draws the held-out test seeds
    (the reported tables); ``split="val"`` the validation seeds (in-training checks, recipe choices);
    ``split="train"`` replays the training seeds (those the demos were generated from, from ``train_first_seed``)."""
    from tgm.sim.seeds import test_seed, train_seeds, val_seed

    check_split(split)
    from tgm.sim.tasks import get_task

    specs, skipped = [], []
    for task in tasks:
        unsupported = dict(getattr(get_task(task), "unsupported_factors", {}) or {})
        for setting in settings:
            if setting in unsupported:
                skipped.append({"task": task, "setting": setting, "reason": unsupported[setting]})
                continue
            for r in range(repeats):
                for e in range(episodes):
                    seed = (test_seed(r, e) if split == "test" else val_seed(r, e) if split == "val"
                            else train_seeds(train_first_seed + r * episodes + e, 1)[0])
                    specs.append({"suite": suite, "task": task, "setting": setting, "repeat": r, "episode": e,
                                  "seed": seed, "split": split})
    return specs, skipped


def record_key(rec: dict) -> tuple:
    return (rec["suite"], rec["task"], rec["setting"], int(rec["repeat"]), int(rec["seed"]))


def wants_strip(spec: dict, selectors) -> bool:
    """Strip selectors: 'E' (episode E of repeat 0, every task and setting), 'TASK:E', 'TASK:SETTING:E',
    'TASK:SETTING:REPEAT:E'; '*' matches anything in a field."""
    for sel in selectors or ():
        parts = str(sel).split(":")
        fields = {1: ("episode",), 2: ("task", "episode"), 3: ("task", "setting", "episode"),
                  4: ("task", "setting", "repeat", "episode")}.get(len(parts))
        if fields is None:
            raise EvaluationError(f"bad strip selector {sel!r}; use E, TASK:E, TASK:SETTING:E or "
                                  "TASK:SETTING:REPEAT:E")
        want = dict(zip(fields, parts))
        want.setdefault("repeat", "0")
        if all(v == "*" or str(spec[k]) == v for k, v in want.items()):
            return True
    return False
