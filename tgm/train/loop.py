"""The training stage: the TGM-VLA network trained on a replay folder.

Optimized replays are consumed through the cyclic alternating sampler (keyframe and demo-augmentation pools in
turn, Sec. III-A); conventional replays through the uniform sampler (the baseline), tasks drawn equally often in
either as ``train.task_balance`` says (RVT-2's task-uniform draws for the baseline). Each step's randomness
(mixup partners, SE(3) draw, stage-2 crop noise) is a pure function of (seed, step), and the sampler's state is
checkpointed, so a run killed at any point and resumed from its last checkpoint ends with the same weights as
an uninterrupted run of the same seed.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from tgm.core.io import atomic_write_json, hash_obj, read_manifest, write_manifest


class TrainingDiverged(RuntimeError):
    """Loss or gradients became NaN/inf or exploded; the last good checkpoint is kept."""


def lr_lambda(warmup: int, total: int):
    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / max(1, warmup)
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
    return f


def _select_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def load_samples(buffer) -> list[dict]:
    """All replay samples in memory as training samples (points, rgb, instruction, action, task, ...)."""
    from tgm.model.batch import make_sample

    out = []
    for i in range(len(buffer)):
        s = buffer[i]
        out.append(make_sample(s["points"], s["rgb"], s["instruction"], s["action"], s["task"],
                               kind=s["kind"], episode=s["episode"], frame=s["frame"],
                               variation=s.get("variation", 0),
                               gripper_open=s.get("gripper_open"), step=s.get("target_keyframe")))
    return out


def training_episodes(samples: list[dict]) -> dict[str, list[dict]]:
    """task -> [{seed, variation}] of the demos behind the replay (seeds parsed from episode file names)."""
    import re

    out: dict[str, dict] = {}
    for s in samples:
        m = re.search(r"seed(\d+)", str(s["episode"]))
        if m:
            out.setdefault(s["task"], {})[int(m.group(1))] = int(s.get("variation", 0))
    return {t: [{"seed": k, "variation": v} for k, v in sorted(d.items())] for t, d in out.items()}


def check_text_dim(model_cfg, encoder_dim: int) -> int:
    """``model.text_dim``, which must be the text encoder's feature size (the network's language input)."""
    from tgm.config import ConfigError

    if model_cfg.text_dim != encoder_dim:
        raise ConfigError(f"model.text_dim is {model_cfg.text_dim} but the {model_cfg.text_encoder} text encoder gives "
                         f"{encoder_dim} features; set model.text_dim={encoder_dim}")
    return model_cfg.text_dim


def _optimizer(net, cfg):
    """AdamW or LAMB; no weight decay on biases and norm parameters."""
    from tgm.train.optim import Lamb

    decay, no_decay = [], []
    for n, p in net.named_parameters():
        (no_decay if p.ndim <= 1 or n.endswith(".bias") else decay).append(p)
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    if cfg.optimizer == "lamb":
        return Lamb(groups, lr=cfg.lr)
    # fused: one kernel over all parameters instead of a dozen small ops per tensor (~10% of a CPU step here)
    return torch.optim.AdamW(groups, lr=cfg.lr, fused=True)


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
        policy = CheckpointPolicy(net, self.embeddings, max_points=self.cfg.replay.max_points)
        out: dict = {}
        n_episodes = 0
        was_training = net.training
        net.eval()
        try:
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


def train_policy(cfg, replay_dir, out_dir, progress: bool = True, stop_after_step: int | None = None,
                 success_check=None, text_cache: str | Path | None = None) -> dict:
    """Train ``cfg`` (an ExperimentConfig) on ``replay_dir``; write checkpoints and a manifest to ``out_dir``.

    ``stop_after_step`` ends the run early (as if killed) after that step's checkpoint logic, for tests.
    ``success_check(net, step) -> {"tasks": {task: rate}, "variations": ...}`` is called every
    ``train.success_check_every`` steps (default: a ``ClosedLoopCheck`` on the demos' training seeds and on
    validation seeds; the manifest's ``diagnosis`` holds its Scenario A/B/C per task).
    ``text_cache``: the instruction-feature cache file (default ``out_dir/text_cache.safetensors``); runs that
    share one (the variants of an ablation) encode each instruction once and skip loading the text encoder.
    """
    from tqdm import tqdm

    from tgm.augment.mixup import MixupPool, applied_mixups
    from tgm.augment.pipeline import augment_for_training
    from tgm.data.replay.reader import ReplayBuffer
    from tgm.model.batch import collate
    from tgm.model.policy import TGMPolicyNet
    from tgm.model.text import build_text_encoder, instruction_features
    from tgm.sim.tasks import task_instructions
    from tgm.train.checkpoint import latest_checkpoint, load_checkpoint, save_checkpoint

    tc = cfg.train
    torch.set_num_threads(max(1, tc.threads))
    out_dir = Path(out_dir)
    ckpt_dir = out_dir / "checkpoints"
    out_dir.mkdir(parents=True, exist_ok=True)
    config_dict = cfg.model_dump(mode="json")
    replay_manifest = read_manifest(replay_dir)
    if replay_manifest is None:
        raise FileNotFoundError(f"{replay_dir} is not a replay folder (no manifest.json)")
    # resume only checkpoints of this very run (whether the stage is finished is the stage contract's question)
    key = hash_obj({"config": config_dict, "replay": replay_manifest.get("content_hash")})
    device = _select_device(tc.device)
    torch.manual_seed(tc.seed)
    t_start = time.perf_counter()

    buffer = ReplayBuffer(replay_dir)
    samples = load_samples(buffer)
    if not samples:
        raise ValueError(f"replay {replay_dir} holds no samples")
    text_encoder = build_text_encoder(cfg.model, cache_path=text_cache or out_dir / "text_cache.safetensors")
    # the training instructions and every other instruction of the trained tasks (the test seeds' paraphrases):
    # the policy folder carries their features, so evaluation never loads the text encoder for these tasks
    instructions = sorted({s["instruction"] for s in samples}
                          | set(task_instructions(sorted({s["task"] for s in samples}))))
    emb = instruction_features(text_encoder, instructions, cfg.model.text_tokens)      # [n, 1 + T, D]
    embedding = {t: emb[i].cpu().numpy().astype(np.float32) for i, t in enumerate(instructions)}
    for s in samples:
        s["embedding"] = embedding[s["instruction"]]

    text_dim = check_text_dim(cfg.model, int(emb.shape[-1]))
    net = TGMPolicyNet(cfg.model, text_dim=text_dim).to(device)
    opt = _optimizer(net, tc)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(tc.warmup_steps, tc.steps))
    sampler = buffer.sampler(tc.batch_size, seed=tc.seed, task_balance=tc.task_balance,
                             keyframe_period=tc.keyframe_period, demo_aug_period=tc.demo_aug_period)
    start, history, running, wall_before = 0, [], {}, 0.0
    mixed = {"samples": 0, "intra_task": 0, "cross_task": 0, "both": 0}   # the measured mixup rates' counts
    ema = _ema_copy(net) if tc.ema_decay > 0 else None
    last = latest_checkpoint(ckpt_dir)
    if last is not None:
        meta = load_checkpoint(last, net, opt, ema=ema)
        extra = meta.get("extra", {})
        if extra.get("key") == key:
            start = int(meta["step"])
            sampler.load_state_dict(extra["sampler"])
            sched.load_state_dict(extra["scheduler"])
            history = extra.get("history", [])
            running = dict(meta.get("metrics", {}))
            wall_before = float(extra.get("wall_s", 0.0))
            mixed.update(extra.get("mixup_counts", {}))
        else:  # a checkpoint of another config: start afresh
            net = TGMPolicyNet(cfg.model, text_dim=text_dim).to(device)
            opt = _optimizer(net, tc)
            sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_lambda(tc.warmup_steps, tc.steps))
            ema = _ema_copy(net) if tc.ema_decay > 0 else None
    ema_pairs = _ema_pairs(ema, net) if ema is not None else None
    pool = MixupPool(samples, np.random.default_rng(tc.seed))
    if success_check is None and tc.success_check_every:
        success_check = ClosedLoopCheck(cfg, training_episodes(samples), embedding)
    use_amp = device.type == "cuda"
    bar = tqdm(total=tc.steps, initial=start, desc=f"train {cfg.variant}", unit="step", disable=not progress,
               dynamic_ncols=True)
    bad_steps, first_loss, step = 0, None, start
    success_curve = [h for h in history if "success" in h]

    def checkpoint(step_done: int) -> None:
        save_checkpoint(ckpt_dir, step_done, net, config_dict, opt, metrics=running, ema=ema,
                        extra={"key": key, "sampler": sampler.state_dict(), "scheduler": sched.state_dict(),
                               "history": history, "wall_s": wall_before + time.perf_counter() - t_start,
                               "mixup_counts": dict(mixed)})
        for old in sorted(ckpt_dir.glob("step_*.safetensors"))[:-2]:   # keep the last two
            old.unlink(missing_ok=True)
            old.with_suffix(".json").unlink(missing_ok=True)

    try:
        for step in range(start, tc.steps):
            idx = sampler.next_batch()
            rng = np.random.default_rng([tc.seed, step])
            pool.rng = rng
            batch_samples = [augment_for_training(pool, int(i), cfg.augment, rng) for i in idx]
            for smp in batch_samples:
                kinds = applied_mixups(smp)
                mixed["samples"] += 1
                mixed["intra_task"] += "intra_task" in kinds
                mixed["cross_task"] += "cross_task" in kinds
                mixed["both"] += len(kinds) == 2
            batch = collate(batch_samples)
            batch = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
            gen = torch.Generator().manual_seed(tc.seed * 1_000_003 + step)
            logged = step % 10 == 0 or step == tc.steps - 1      # the history's steps get the detailed metrics
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_amp):
                loss, metrics = net.loss(batch, generator=gen, detailed=logged)
            opt.zero_grad(set_to_none=True)
            if not torch.isfinite(loss):
                bad_steps += 1
            else:
                loss.backward()
                gnorm = torch.nn.utils.clip_grad_norm_(net.parameters(), tc.grad_clip)
                if not torch.isfinite(gnorm):
                    bad_steps += 1
                    opt.zero_grad(set_to_none=True)
                else:
                    bad_steps = 0
                    opt.step()
                    if ema_pairs is not None:
                        torch._foreach_lerp_(ema_pairs[0], ema_pairs[1], 1.0 - tc.ema_decay)
            sched.step()
            lv = float(loss.detach())
            first_loss = lv if first_loss is None and math.isfinite(lv) else first_loss
            if bad_steps >= 3 or (first_loss is not None and math.isfinite(lv) and lv > 1e3 * max(first_loss, 1.0)):
                raise TrainingDiverged(
                    f"training {cfg.variant} diverged at step {step} (loss {lv:.3g}); last good checkpoint kept in "
                    f"{ckpt_dir}. Try a lower train.lr (now {tc.lr}) or a smaller train.grad_clip.")
            for k, v in metrics.items():
                running[k] = 0.9 * running.get(k, v) + 0.1 * v
            if logged:
                history.append({"step": step, "lr": sched.get_last_lr()[0], **{k: round(v, 5) for k, v in metrics.items()}})
            bar.set_postfix(loss=f"{running.get('loss', lv):.3f}", err_cm=f"{100 * running.get('stage1_error_m', 0):.1f}")
            bar.update(1)
            step_done = step + 1
            if success_check is not None and tc.success_check_every and step_done % tc.success_check_every == 0:
                rates = success_check(net, step_done)
                history.append({"step": step_done, "success": rates})
                success_curve.append(history[-1])
            if (step_done % tc.checkpoint_every == 0 or step_done == tc.steps) and bad_steps == 0:
                checkpoint(step_done)   # never checkpoint in the middle of a run of bad steps
            if stop_after_step is not None and step_done >= stop_after_step:
                bar.close()
                return {"complete": False, "step": step_done}
    finally:
        bar.close()
    final = out_dir / "policy"
    save_policy(final, ema if ema is not None else net, cfg, embedding)
    wall = time.perf_counter() - t_start
    manifest = {
        "stage": "train", "variant": cfg.variant, "preset": cfg.preset, "key": key, "complete": True,
        "steps": tc.steps, "resumed_from_step": start, "policy": str(final), "replay": str(replay_dir),
        "replay_content_hash": replay_manifest.get("content_hash"), "replay_strategy": buffer.strategy,
        "num_samples": len(samples), "wall_time_s": round(wall + wall_before, 2),
        "samples_per_s": round((tc.steps - start) * tc.batch_size / max(wall, 1e-9), 2),
        "final_metrics": {k: round(v, 5) for k, v in running.items()}, "history": history,
        # the fraction of training samples each mixup was applied to (drawn independently; below the configured
        # probability where the pool had no partner): over the whole run, resumed parts included
        "mixup_rates": mixup_rates(mixed),
        "success_curve": success_curve, "diagnosis": _diagnosis(success_curve), "device": str(device), "parameters": sum(p.numel() for p in net.parameters()),
    }
    manifest["success_checks"] = _success_check_summary(success_curve, manifest["diagnosis"])
    from tgm.train.action_errors import action_error_metrics   # translation / rotation errors (cm, deg)

    manifest["action_errors"] = action_error_metrics(ema if ema is not None else net, cfg, samples, embedding, tc.seed)
    write_manifest(out_dir, manifest)
    return manifest


def mixup_rates(counts: dict) -> dict:
    n = max(1, int(counts["samples"]))
    return {"intra_task": round(counts["intra_task"] / n, 4), "cross_task": round(counts["cross_task"] / n, 4),
            "both": round(counts["both"] / n, 4), "samples": int(counts["samples"])}


def _ema_copy(net):
    import copy

    ema = copy.deepcopy(net)
    for p in ema.parameters():
        p.requires_grad_(False)
    return ema


def _ema_pairs(ema, net) -> tuple[list, list]:
    """(average, live) floating-point tensors of the two state dicts, in the same order; the live ones share
    storage with the parameters and buffers, so they follow the optimizer's in-place updates."""
    live, avg = net.state_dict(), ema.state_dict()
    keys = [k for k, v in live.items() if v.is_floating_point()]
    return [avg[k] for k in keys], [live[k] for k in keys]


def save_policy(directory, net, cfg, embedding: dict) -> Path:
    """The deployable policy: ``model.safetensors``, ``text.safetensors`` (the features of the training instructions
    and of every other instruction of the trained tasks, [n, 1 + T, D], so evaluation needs the text encoder only
    for an instruction outside those tasks) and
    ``policy.json`` (config, the instructions in that order)."""
    from safetensors.torch import save

    from tgm.core.io import atomic_write_bytes

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    import hashlib

    model_blob = save(state)
    atomic_write_bytes(directory / "model.safetensors", model_blob)
    instructions = sorted(embedding)
    feats = torch.from_numpy(np.stack([np.asarray(embedding[t], np.float32) for t in instructions]))
    text_blob = save({"features": feats.contiguous()})
    atomic_write_bytes(directory / "text.safetensors", text_blob)
    atomic_write_json(directory / "policy.json", {
        "format": 2, "config": cfg.model_dump(mode="json"), "text_dim": int(feats.shape[-1]),
        "instructions": instructions,   # checked by the loader (tgm.model.policy.load_checkpoint_policy)
        "sha256": {"model.safetensors": hashlib.sha256(model_blob).hexdigest(),
                   "text.safetensors": hashlib.sha256(text_blob).hexdigest()}})
    return directory
