"""The in-training closed-loop check (Sec. III-A's stepwise diagnostic) and the Scenario A/B/C diagnosis it feeds.

The check runs in the training process with the live network, wherever that network lives: the policy builds its
inputs on the network's device (``TGMPolicyNet.predict_many``) and copies the action back once."""

from __future__ import annotations

import time

import numpy as np


def training_episodes(samples: list[dict]) -> dict[str, list[dict]]:
    """task -> [{seed, variation}] of the demos behind the replay (seeds parsed from episode file names; the
    variation the environment builds on the seed, which another naming of its scene, demos.name_each, does not
    carry)."""
    import re

    from tgm.sim.env import seed_variation

    seeds: dict[str, set] = {}
    for s in samples:
        m = re.search(r"seed(\d+)", str(s["episode"]))
        if m:
            seeds.setdefault(s["task"], set()).add(int(m.group(1)))
    return {t: [{"seed": k, "variation": seed_variation(t, k)} for k in sorted(d)] for t, d in seeds.items()}


class ClosedLoopCheck:
    """The short in-training success check (Sec. III-A's stepwise diagnostic), run in this process with the live
    network: ``train.success_check_episodes`` episodes per task on training seeds (the demos' seeds, a different
    window of them at each check) and as many on validation seeds (``tgm.sim.seeds.val_seed(0, i)``, the same
    ones at every check, so the curve moves with the policy only; never a test seed). Returns
    ``{"tasks", "variations"}`` (training seeds: the success curve of Scenarios A and B), ``"val": {"tasks",
    "variations", "seeds"}`` (validation seeds: the held-out success of Scenario C), ``"seconds"`` and
    ``"episodes"``. ``splits``: which of the two to run ("train", "val")."""

    def __init__(self, cfg, episodes_by_task: dict[str, list[dict]], embeddings: dict,
                 splits: tuple[str, ...] = ("train", "val")):
        unknown = set(splits) - {"train", "val"}
        if unknown:
            raise ValueError(f"in-training checks run on train and val seeds only (test seeds are for the reported "
                             f"tables); got {sorted(unknown)}")
        self.cfg = cfg
        self.episodes = episodes_by_task      # task -> [{seed, variation}] of the training demos
        self.embeddings = embeddings
        self.splits = tuple(splits)
        self.max_actions = cfg.train.success_check_max_actions or cfg.eval.max_actions
        self.envs: dict = {}

    def val_episodes(self, task: str) -> list[dict]:
        """The validation episodes of ``task`` this check runs (the same at every check)."""
        from tgm.sim.env import seed_variation
        from tgm.sim.seeds import val_seed

        seeds = [val_seed(0, i) for i in range(self.cfg.train.success_check_episodes)]
        return [{"seed": s, "variation": seed_variation(task, s)} for s in seeds]

    def train_episodes(self, task: str, step: int) -> list[dict]:
        eps, n = self.episodes.get(task, []), self.cfg.train.success_check_episodes
        return eps[(step // max(1, self.cfg.train.success_check_every)) % max(1, len(eps))::][:n] or eps[:n]

    def __call__(self, net, step: int) -> dict:
        from tgm.evaluate.rollout import run_episode
        from tgm.model.policy import CheckpointPolicy
        from tgm.sim.env import TgmEnv, env_options

        t0 = time.perf_counter()
        was_training = net.training           # before the policy puts the network in eval mode
        out: dict = {}
        n_episodes = 0
        try:
            policy = CheckpointPolicy(net, self.embeddings, max_points=self.cfg.replay.max_points)
            for split in self.splits:
                rates, per_variation, seeds = {}, {}, {}
                for task in sorted(self.episodes):
                    env = self.envs.get(task)
                    if env is None:
                        env = self.envs[task] = TgmEnv(task, **env_options(self.cfg.sim))
                    picked = self.train_episodes(task, step) if split == "train" else self.val_episodes(task)
                    wins = []
                    for e in picked:
                        rec = run_episode(env, policy, int(e["seed"]), max_actions=self.max_actions)
                        wins.append(bool(rec["success"]))
                        per_variation.setdefault(task, {}).setdefault(str(e["variation"]), []).append(wins[-1])
                    n_episodes += len(picked)
                    rates[task] = float(np.mean(wins)) if wins else 0.0
                    seeds[task] = [int(e["seed"]) for e in picked]
                out[split] = {"tasks": rates, "variations": {t: {v: float(np.mean(w)) for v, w in d.items()}
                                                             for t, d in per_variation.items()}, "seeds": seeds}
        finally:
            net.train(was_training)
        train = out.get("train", {"tasks": {}, "variations": {}})
        res = {"tasks": train["tasks"], "variations": train["variations"]}
        if "val" in out:
            res["val"] = out["val"]
        res.update(seconds=round(time.perf_counter() - t0, 3), episodes=n_episodes)
        return res


def _diagnosis(success_curve: list[dict]) -> dict:
    """Scenario A/B/C per task: the training-seed curves (A, B) against the validation-seed success (C)."""
    from dataclasses import asdict

    from tgm.train.diagnostics import diagnose

    curves, variations, val = {}, {}, {}
    for h in success_curve:
        for t, r in h["success"]["tasks"].items():
            curves.setdefault(t, []).append(r)
        for t, d in h["success"].get("variations", {}).items():
            for v, r in d.items():
                variations.setdefault(t, {}).setdefault(v, []).append(r)
        for t, r in h["success"].get("val", {}).get("tasks", {}).items():
            val.setdefault(t, []).append(r)
    if not curves and val:      # a check on validation seeds only: its curve is the one there is (no C)
        curves, val = val, {}
    return ({t: asdict(d) for t, d in diagnose(curves, variations, validation_curves=val).items()}
            if curves else {})


def _success_check_summary(success_curve: list[dict], diagnosis: dict) -> dict:
    """How many in-training checks ran, what they cost, and the diagnosis per task as table rows."""
    from tgm.train.diagnostics import diagnosis_rows

    secs = [float(h["success"].get("seconds", 0.0)) for h in success_curve]
    return {"checks": len(success_curve), "steps": [h["step"] for h in success_curve],
            "episodes_per_check": [h["success"].get("episodes") for h in success_curve],
            "seconds_total": round(sum(secs), 3), "seconds_per_check": round(sum(secs) / len(secs), 3) if secs else None,
            "diagnosis_table": diagnosis_rows(diagnosis)}
