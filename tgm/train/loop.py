"""The training stage: the TGM-VLA network trained on a replay folder.

Optimized replays are consumed through the cyclic alternating sampler (keyframe and demo-augmentation pools in
turn, Sec. III-A); conventional replays through the uniform sampler (the baseline), tasks drawn equally often in
either as ``train.task_balance`` says (RVT-2's task-uniform draws for the baseline). Each step's randomness
(mixup partners, SE(3) draw, stage-2 crop noise) is a pure function of (seed, step), and the sampler's state is
checkpointed, so a run killed at any point and resumed from its last checkpoint ends with the same weights as
an uninterrupted run of the same seed.

``Trainer`` holds one run: ``setup`` (replay, instruction features, network, optimizer, schedule, sampler,
weight average), ``resume`` (the last checkpoint of this very run), ``step`` (one optimizer step on one batch,
with no host synchronisation), ``finish`` (the policy folder and the manifest); ``run`` strings them together
with logging, checks and checkpoints. ``train.devices > 1`` trains data-parallel (``tgm.train.distributed``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import torch

from tgm.core.io import hash_obj, read_manifest, write_manifest
from tgm.train.closed_loop import ClosedLoopCheck, _diagnosis, _success_check_summary, training_episodes
from tgm.train.data import MIXUP_KEYS

LOG_EVERY = 10        # the history's steps get the detailed metrics; host syncs happen on these steps only


class TrainingDiverged(RuntimeError):
    """Loss or gradients became NaN/inf or exploded; the last good checkpoint is kept."""


def lr_lambda(warmup: int, total: int):
    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / max(1, warmup)
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
    return f


def select_device(name: str) -> torch.device:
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
                               gripper_open=s.get("gripper_open"), step=s.get("target_keyframe"),
                               semantic=s.get("semantic"), scene_colors=s.get("scene_colors", [])))
    return out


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
    # fused: one kernel over all parameters instead of a dozen small ops per tensor (~10% of a CPU step here);
    # it also skips a step on the device when told a gradient was not finite (``found_inf``: no host sync)
    return torch.optim.AdamW(groups, lr=cfg.lr, fused=True)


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


def mixup_rates(counts: dict) -> dict:
    n = max(1, int(counts["samples"]))
    return {"intra_task": round(counts["intra_task"] / n, 4), "cross_task": round(counts["cross_task"] / n, 4),
            "both": round(counts["both"] / n, 4), "color_swap": round(counts.get("color_swap", 0) / n, 4),
            "color_distractor": round(counts.get("color_distractor", 0) / n, 4), "samples": int(counts["samples"])}


def save_policy(directory, net, cfg, embedding: dict) -> Path:
    """The deployable policy folder (``tgm.model.policy_folder``, its one writer)."""
    from tgm.model.policy_folder import write_policy_folder

    return write_policy_folder(directory, net, cfg.model_dump(mode="json"), embedding)


class Trainer:
    """One training run of ``cfg`` on ``replay_dir`` into ``out_dir`` (see the module docstring). ``device``
    overrides ``train.device`` (tests run the step on the ``meta`` device); ``rank``/``world``: this process's
    place in a data-parallel group."""

    def __init__(self, cfg, replay_dir, out_dir, *, progress: bool = True, success_check=None,
                 text_cache: str | Path | None = None, device: str | torch.device | None = None):
        from tgm.train.distributed import rank_device, world

        self.cfg, self.tc = cfg, cfg.train
        self.replay_dir, self.out_dir = replay_dir, Path(out_dir)
        self.ckpt_dir = self.out_dir / "checkpoints"
        self.progress, self.success_check, self.text_cache = progress, success_check, text_cache
        self.rank, self.world = world()
        self.device = rank_device(select_device(self.tc.device) if device is None else torch.device(device),
                                  self.rank)
        if self.device.type == "cuda":
            torch.cuda.set_device(self.device)      # NCCL's collectives (the setup's barrier) use the current device
        self.config_dict = cfg.model_dump(mode="json")
        self.start, self.history, self.wall_before = 0, [], 0.0
        self.mixed = dict.fromkeys(MIXUP_KEYS, 0)   # the augmentations' counts (their rates in the manifest)
        self.running: dict[str, torch.Tensor] = {}
        self.t_start = time.perf_counter()

    # -------------------------------------------------------------------------------------------- setup
    def setup(self) -> None:
        """Replay samples, instruction features, then ``build_model``."""
        from tgm.data.replay.reader import ReplayBuffer
        from tgm.model.text import build_text_encoder, instruction_features
        from tgm.sim.tasks import task_instructions

        torch.set_num_threads(max(1, self.tc.threads))
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.replay_manifest = read_manifest(self.replay_dir)
        if self.replay_manifest is None:
            raise FileNotFoundError(f"{self.replay_dir} is not a replay folder (no manifest.json)")
        # resume only checkpoints of this very run (whether the stage is finished is the stage contract's question)
        self.key = hash_obj({"config": self.config_dict, "replay": self.replay_manifest.get("content_hash")})
        torch.manual_seed(self.tc.seed)
        self.t_start = time.perf_counter()
        self.buffer = ReplayBuffer(self.replay_dir)
        self.samples = load_samples(self.buffer)
        if not self.samples:
            raise ValueError(f"replay {self.replay_dir} holds no samples")
        # the training instructions and every other instruction of the trained tasks (the test seeds'
        # paraphrases): the policy folder carries their features, so evaluation never loads the text encoder
        instructions = sorted({s["instruction"] for s in self.samples}
                              | set(task_instructions(sorted({s["task"] for s in self.samples}))))
        if self.rank:             # data-parallel: rank 0 fills the feature cache, the others read it
            torch.distributed.barrier()
        text_encoder = build_text_encoder(self.cfg.model,
                                          cache_path=self.text_cache or self.out_dir / "text_cache.safetensors")
        emb = instruction_features(text_encoder, instructions, self.cfg.model.text_tokens)      # [n, 1 + T, D]
        if self.world > 1 and self.rank == 0:
            torch.distributed.barrier()
        self.embedding = {t: emb[i].cpu().numpy().astype(np.float32) for i, t in enumerate(instructions)}
        for s in self.samples:
            s["embedding"] = self.embedding[s["instruction"]]
        self.build_model(check_text_dim(self.cfg.model, int(emb.shape[-1])))
        self.sampler = self.buffer.sampler(self.tc.batch_size, seed=self.tc.seed, task_balance=self.tc.task_balance,
                                           keyframe_period=self.tc.keyframe_period,
                                           demo_aug_period=self.tc.demo_aug_period)
        if self.success_check is None and self.tc.success_check_every and self.rank == 0:
            self.success_check = ClosedLoopCheck(self.cfg, training_episodes(self.samples), self.embedding)

    def build_model(self, text_dim: int) -> None:
        """The network on the device, its optimizer, schedule and weight average (built once per run)."""
        from tgm.model.policy import TGMPolicyNet

        self.net = TGMPolicyNet(self.cfg.model, text_dim=text_dim).to(self.device)
        self.opt = _optimizer(self.net, self.tc)
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lr_lambda(self.tc.warmup_steps, self.tc.steps))
        self.model = self.net
        if self.world > 1:      # unused parameters: stage 1's action head when stage 2 predicts the action
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            # (wrapping broadcasts rank 0's initial weights to every rank)
            self.model = DistributedDataParallel(self.net, device_ids=ids, find_unused_parameters=True)
        self.ema = _ema_copy(self.net) if self.tc.ema_decay > 0 else None
        # on-device state of the step: no host sync until a logging step reads it
        dev = self.device
        self.bad = torch.zeros((), device=dev)              # consecutive bad (non-finite) steps
        self.worst = torch.zeros((), device=dev)            # the longest run of them since the last read
        self.exploded = torch.zeros((), dtype=torch.bool, device=dev)
        self.first_loss = torch.full((), float("nan"), device=dev)
        self.fused_skip = isinstance(self.opt, torch.optim.AdamW) and bool(self.opt.defaults.get("fused"))
        self.ema_pairs = _ema_pairs(self.ema, self.net) if self.ema is not None else None

    def resume(self) -> int:
        """Load the last checkpoint when it is this run's (same config and replay); the step to start from."""
        from tgm.train.checkpoint import checkpoint_meta, latest_checkpoint, load_checkpoint

        last = latest_checkpoint(self.ckpt_dir)
        if last is None or checkpoint_meta(last).get("extra", {}).get("key") != self.key:
            return 0          # none, or a checkpoint of another config: start afresh
        meta = load_checkpoint(last, self.net, self.opt, ema=self.ema)
        extra = meta["extra"]
        self.start = int(meta["step"])
        self.sampler.load_state_dict(extra["sampler"])
        self.sched.load_state_dict(extra["scheduler"])
        self.history = extra.get("history", [])
        self.running = {k: torch.tensor(float(v), dtype=self._acc, device=self.device)
                        for k, v in meta.get("metrics", {}).items()}
        self.wall_before = float(extra.get("wall_s", 0.0))
        self.mixed.update(extra.get("mixup_counts", {}))
        if extra.get("first_loss") is not None:
            self.first_loss.fill_(float(extra["first_loss"]))
        # the checkpoint of a check step is written before its check (a crashing check loses no training):
        # run a check the checkpoint does not hold yet
        if self._check_due(self.start) and not any(h.get("step") == self.start and "success" in h
                                                   for h in self.history):
            self.run_check(self.start)
        return self.start

    @property
    def _acc(self) -> torch.dtype:     # the running metrics' dtype: Python float's double (MPS has none)
        return torch.float32 if self.device.type == "mps" else torch.float64

    # --------------------------------------------------------------------------------------------- steps
    def loader(self, start: int, stop: int):
        from tgm.train.data import StepBatches, StepIndices, step_loader

        self.indices = StepIndices(self.sampler, start, stop)
        data = StepBatches(self.samples, self.cfg.augment, self.tc.seed, self.rank, self.world, self.embedding)
        return step_loader(data, self.indices, self.cfg.train.workers, pin_memory=self.device.type == "cuda")

    def heatmap_norm(self, batch: dict):
        """Data-parallel shards: each heatmap term divided by the global batch's valid views over the ranks."""
        if self.world == 1:
            return None
        from tgm.train.distributed import all_sum

        with torch.no_grad():
            return all_sum(self.net.heatmap_valid_counts(batch)) / self.world

    def step(self, batch: dict, step: int, detailed: bool) -> dict:
        """One optimizer step on ``batch`` (on the device); the metrics as 0-dim device tensors. A step with a
        non-finite loss or gradient changes no weight and no optimizer state (counted in ``self.bad``)."""
        tc, use_amp = self.tc, self.device.type == "cuda"
        with torch.autocast("cuda" if use_amp else "cpu", dtype=torch.bfloat16, enabled=use_amp):
            loss, metrics = self.model(batch, detailed=detailed, heatmap_norm=self.heatmap_norm(batch))
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        gnorm = torch.nn.utils.clip_grad_norm_(self.net.parameters(), tc.grad_clip)
        ok = torch.isfinite(loss.detach()) & torch.isfinite(gnorm)
        if self.world > 1:
            from tgm.train.distributed import all_sum

            ok = all_sum(ok.float()) == self.world          # every rank skips a step any rank found bad
        if self.fused_skip:
            self.opt.found_inf = (~ok).float()
            self.opt.step()
        elif bool(ok):                                      # LAMB: the one host sync of a step
            self.opt.step()
        if self.ema_pairs is not None:      # the average moves only when the weights did
            w = ok.float() * (1.0 - tc.ema_decay)
            torch._foreach_lerp_(self.ema_pairs[0], self.ema_pairs[1], [w] * len(self.ema_pairs[0]))
        self.sched.step()
        lv = loss.detach().float()
        self.bad = (self.bad + 1) * (~ok)
        self.worst = torch.maximum(self.worst, self.bad)
        finite = torch.isfinite(lv)
        self.first_loss = torch.where(torch.isnan(self.first_loss) & finite, lv, self.first_loss)
        self.exploded |= finite & (lv > 1e3 * self.first_loss.clamp_min(1.0))
        for k, v in metrics.items():
            v = v.to(self._acc)
            self.running[k] = 0.9 * self.running.get(k, v) + 0.1 * v
        return metrics

    def check_health(self, step: int) -> None:
        """The divergence guard, read on logging and checkpoint steps: three bad steps in a row, or a loss 1000
        times the first one."""
        if float(self.worst) >= 3 or bool(self.exploded):
            raise TrainingDiverged(
                f"training {self.cfg.variant} diverged at step {step}; last good checkpoint kept in "
                f"{self.ckpt_dir}. Try a lower train.lr (now {self.tc.lr}) or a smaller train.grad_clip.")

    def log(self, step: int, metrics: dict) -> None:
        """A logging step's metrics (averaged over the ranks) into the history."""
        from tgm.train.distributed import all_mean

        keys = list(metrics)
        vals = all_mean(torch.stack([metrics[k].float() for k in keys])).tolist()
        if self.rank == 0:
            self.history.append({"step": step, "lr": self.sched.get_last_lr()[0],
                                 **{k: round(v, 5) for k, v in zip(keys, vals)}})

    def _check_due(self, step_done: int) -> bool:
        every = self.tc.success_check_every
        return self.success_check is not None and bool(every) and step_done % every == 0

    def run_check(self, step_done: int) -> None:
        rates = self.success_check(self.net, step_done)
        self.history.append({"step": step_done, "success": rates})

    def checkpoint(self, step_done: int) -> None:
        from tgm.train.checkpoint import save_checkpoint

        running = {k: float(v) for k, v in self.running.items()}
        first = float(self.first_loss)
        save_checkpoint(self.ckpt_dir, step_done, self.net, self.config_dict, self.opt, metrics=running,
                        ema=self.ema, extra={
                            "key": self.key, "sampler": self.indices.state_after(step_done - 1),
                            "scheduler": self.sched.state_dict(), "history": self.history,
                            "wall_s": self.wall_before + time.perf_counter() - self.t_start,
                            "mixup_counts": dict(self.mixed), "first_loss": None if math.isnan(first) else first})
        for old in sorted(self.ckpt_dir.glob("step_*.safetensors"))[:-2]:   # keep the last two
            old.unlink(missing_ok=True)
            old.with_suffix(".json").unlink(missing_ok=True)

    def run(self, stop_after_step: int | None = None) -> dict:
        """Steps from the resumed one to ``train.steps`` (or ``stop_after_step``, as if killed), then ``finish``."""
        from tqdm import tqdm

        from tgm.train.data import to_device

        tc, lead = self.tc, self.rank == 0
        bar = tqdm(total=tc.steps, initial=self.start, desc=f"train {self.cfg.variant}", unit="step",
                   disable=not (self.progress and lead), dynamic_ncols=True)
        try:
            for host_batch in self.loader(self.start, tc.steps):
                step = host_batch.pop("step")
                for k, v in host_batch.pop("mixup_counts").items():
                    self.mixed[k] += v
                step_done = step + 1
                logged = step % LOG_EVERY == 0 or step == tc.steps - 1
                metrics = self.step(to_device(host_batch, self.device), step, detailed=logged)
                saving = step_done % tc.checkpoint_every == 0 or step_done == tc.steps
                if logged or saving:
                    self.check_health(step)
                if logged:
                    self.log(step, metrics)
                    bar.set_postfix(loss=f"{float(self.running['loss']):.3f}",
                                    err_cm=f"{100 * float(self.running.get('stage1_error_m', 0)):.1f}")
                bar.update(1)
                if saving and float(self.bad) == 0:
                    if lead:
                        self.checkpoint(step_done)  # never in the middle of a run of bad steps; before the check
                if lead and self._check_due(step_done):
                    self.run_check(step_done)
                if stop_after_step is not None and step_done >= stop_after_step:
                    return {"complete": False, "step": step_done}
        finally:
            bar.close()
        return self.finish() if lead else {"complete": True, "rank": self.rank}

    def finish(self) -> dict:
        """The policy folder (the weight average when there is one) and the stage's manifest."""
        tc = self.tc
        final = self.out_dir / "policy"
        save_policy(final, self.ema if self.ema is not None else self.net, self.cfg, self.embedding)
        wall = time.perf_counter() - self.t_start
        success_curve = [h for h in self.history if "success" in h]
        manifest = {
            "stage": "train", "variant": self.cfg.variant, "preset": self.cfg.preset, "key": self.key,
            "complete": True, "steps": tc.steps, "resumed_from_step": self.start, "policy": str(final),
            "replay": str(self.replay_dir), "replay_content_hash": self.replay_manifest.get("content_hash"),
            "replay_strategy": self.buffer.strategy, "num_samples": len(self.samples),
            "wall_time_s": round(wall + self.wall_before, 2),
            "samples_per_s": round((tc.steps - self.start) * tc.batch_size / max(wall, 1e-9), 2),
            "final_metrics": {k: round(float(v), 5) for k, v in self.running.items()}, "history": self.history,
            # the fraction of training samples each mixup was applied to (drawn independently; below the
            # configured probability where the pool had no partner): over the whole run, resumed parts included
            "mixup_rates": mixup_rates(self.mixed),
            "success_curve": success_curve, "diagnosis": _diagnosis(success_curve), "device": str(self.device),
            "devices": self.world, "parameters": sum(p.numel() for p in self.net.parameters()),
        }
        manifest["success_checks"] = _success_check_summary(success_curve, manifest["diagnosis"])
        from tgm.train.action_errors import action_error_metrics   # translation / rotation errors (cm, deg)

        manifest["action_errors"] = action_error_metrics(self.ema if self.ema is not None else self.net, self.cfg,
                                                         self.samples, self.embedding, tc.seed)
        write_manifest(self.out_dir, manifest)
        return manifest


def _train_rank(cfg, replay_dir, out_dir, progress, stop_after_step, success_check, text_cache) -> dict:
    trainer = Trainer(cfg, replay_dir, out_dir, progress=progress, success_check=success_check,
                      text_cache=text_cache)
    trainer.setup()
    trainer.resume()
    return trainer.run(stop_after_step)


def train_policy(cfg, replay_dir, out_dir, progress: bool = True, stop_after_step: int | None = None,
                 success_check=None, text_cache: str | Path | None = None) -> dict:
    """Train ``cfg`` (an ExperimentConfig) on ``replay_dir``; write checkpoints and a manifest to ``out_dir``.

    ``stop_after_step`` ends the run early (as if killed) after that step's checkpoint logic, for tests.
    ``success_check(net, step) -> {"tasks": {task: rate}, "variations": ...}`` is called every
    ``train.success_check_every`` steps (default: a ``ClosedLoopCheck`` on the demos' training seeds and on
    validation seeds; the manifest's ``diagnosis`` holds its Scenario A/B/C per task).
    ``text_cache``: the instruction-feature cache file (default ``out_dir/text_cache.safetensors``); runs that
    share one (the variants of an ablation) encode each instruction once and skip loading the text encoder.
    ``train.devices > 1``: that many data-parallel ranks, spawned here (or the ranks of a ``torchrun``).
    """
    from tgm.train import distributed

    from tgm.config import ConfigError

    args = (cfg, replay_dir, out_dir, progress, stop_after_step, success_check, text_cache)
    devices = cfg.train.devices
    if cfg.train.batch_size % devices:
        raise ConfigError(f"train.batch_size {cfg.train.batch_size} is not a multiple of train.devices {devices} "
                          "(the global batch is split evenly over the ranks)")
    if distributed.init_from_env(select_device(cfg.train.device)):
        try:
            return _train_rank(*args)
        finally:
            distributed.dist.destroy_process_group()
    if devices > 1 and distributed.world()[1] == 1:
        return distributed.launch(devices, select_device(cfg.train.device), _train_rank, args,
                                  f"training {cfg.variant}")
    return _train_rank(*args)
