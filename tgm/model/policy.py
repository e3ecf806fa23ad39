"""The two-stage TGM-VLA policy network (Fig. 2): coarse heatmaps over the whole scene, then a zoomed re-render.

Stage 1 renders the scene cube (``SCENE_BOUNDS``) and predicts one heatmap per view; back-projection picks the 3D
point with the highest summed score. Stage 2 (coarse to fine) re-renders a small cube around that point (during
training, around the target plus noise, so stage 2 sees the errors stage 1 will make) and refines the position;
rotation, gripper and collision come from stage-2 features at the location (the target's during training, the
prediction's at inference). Losses: per-view pixel cross-entropy against normalised Gaussian targets (multi-peak
under intra-task mixup), cross-entropy for rotation bins, gripper and collision.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from tgm.core.action import ACTION_DIM, decode_rotation
from tgm.core.bounds import SCENE_BOUNDS
from tgm.model.network import StageNet, grounding_loss
from tgm.model.render import (
    as_bounds,
    back_project,
    gaussian_heatmaps,
    heatmap_valid,
    render_views,
    zoom_bounds,
)


def heatmap_cross_entropy(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                          norm: torch.Tensor | None = None) -> torch.Tensor:
    """Cross-entropy over each view's pixels: logits/target [B, V, S, S], target normalised per view; views whose
    target lies outside the rendered cube (``valid`` [B, V] false) do not count. The sum is divided by the valid
    views' count, or by ``norm`` (a data-parallel shard: the global count divided by the number of shards, so
    the mean of the shards' losses is the global batch's)."""
    logp = F.log_softmax(logits.flatten(2), dim=-1)
    ce = -(target.flatten(2) * logp).sum(-1)                                   # [B, V]
    w = valid.float()
    return (ce * w).sum() / (w.sum() if norm is None else norm).clamp_min(1.0)


def rotation_cross_entropy(logits: torch.Tensor, bins: torch.Tensor, sigma: float = 0.0) -> torch.Tensor:
    """Rotation loss: logits [B, 3, K] against bins [B, 3], cross-entropy summed over the three Euler axes (as
    RVT sums its per-axis terms) and averaged over the batch. ``sigma > 0``: the target is a wrapped Gaussian over
    the bins (Euler angles are circular), so a prediction one bin off is nearly right rather than as wrong as
    any other bin; ``sigma = 0`` is the one-hot target."""
    k = logits.shape[-1]
    logp = F.log_softmax(logits, dim=-1)
    if sigma <= 0:
        return -logp.gather(-1, bins.unsqueeze(-1)).squeeze(-1).sum(-1).mean()
    d = (torch.arange(k, device=logits.device).view(1, 1, k) - bins.unsqueeze(-1)).abs()
    d = torch.minimum(d, k - d).float()
    target = torch.exp(-0.5 * (d / sigma) ** 2)
    target = target / target.sum(-1, keepdim=True)
    return -(target * logp).sum(-1).sum(-1).mean()


class TGMPolicyNet(nn.Module):
    def __init__(self, cfg, text_dim: int | None = None, scene_bounds=SCENE_BOUNDS):
        super().__init__()
        self.cfg = cfg
        self.text_dim = int(text_dim or cfg.text_dim)
        self.register_buffer("scene_bounds", torch.tensor(scene_bounds, dtype=torch.float32), persistent=False)
        r = cfg.render
        self.invert = cfg.color_stream == "invert"
        self.stage1 = StageNet(cfg, r.image_size, self.text_dim)
        self.stage2 = StageNet(cfg, r.stage2_image_size, self.text_dim) if cfg.coarse_to_fine else None

    # ------------------------------------------------------------------------------------------ rendering
    def scene_points(self, batch: dict) -> dict:
        """The batch the views are rendered from: with ``robot_points = "drop"``, without the points whose label
        bits mark the robot (``MASK_ROBOT``), in training and at inference alike."""
        if self.cfg.robot_points == "keep":
            return batch
        from tgm.core.types import MASK_ROBOT

        if batch.get("semantic") is None:
            raise ValueError("model.robot_points = 'drop' needs each point's label bits (a replay built from demos "
                             "that record the robot's mask, or observations with the cameras' robot masks)")
        keep = (batch["semantic"] & MASK_ROBOT) == 0
        if self.training and bool(keep.all()):   # a training batch always shows some of the arm: labels without the bit
            raise ValueError("model.robot_points = 'drop' found no point labelled as the robot's: the demos predate "
                             "the MASK_ROBOT label bit; regenerate them (tgm demos generate) and rebuild the replay")
        return {**batch, **{k: batch[k][keep] for k in ("points", "rgb", "batch_index", "semantic")}}

    def render(self, batch: dict, bounds, size: int):
        batch = self.scene_points(batch)
        named, teacher = None, self.cfg.color_grounding_teacher and self.training
        if self.cfg.color_grounding_oracle or teacher:     # the named object's mask (0 without labels)
            from tgm.core.types import MASK_NAMED

            sem = batch.get("semantic")
            named = torch.zeros(len(batch["points"]), dtype=torch.bool, device=batch["points"].device) \
                if sem is None else (sem & MASK_NAMED) > 0
        views = render_views(batch["points"], batch["rgb"], bounds, size, batch_index=batch["batch_index"],
                             batch_size=batch["batch_size"], invert=self.invert, named=named)
        if teacher:             # -1 on the samples without a named object: the grounding uses its own read there
            has = torch.zeros(batch["batch_size"], device=named.device).index_add_(
                0, batch["batch_index"].to(named.device), named.float()) > 0
            views = views._replace(named=torch.where(has[:, None, None, None, None], views.named, -1.0))
        return views

    def _stage(self, net: StageNet, batch: dict, bounds: torch.Tensor):
        views = self.render(batch, bounds, net.image_size)
        return net(views, batch["text"], batch.get("proprio")), views.bounds

    # ------------------------------------------------------------------------------------------- training
    def forward(self, batch: dict, generator: torch.Generator | None = None, detailed: bool = True,
                heatmap_norm=None) -> tuple[torch.Tensor, dict]:
        """``loss`` (the module's call, so DistributedDataParallel sees the training forward pass)."""
        if heatmap_norm is None:
            return self.loss(batch, generator=generator, detailed=detailed)
        return self.loss(batch, generator=generator, detailed=detailed, heatmap_norm=heatmap_norm)

    def loss(self, batch: dict, generator: torch.Generator | None = None, detailed: bool = True,
             heatmap_norm: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, dict]:
        """Total loss and metrics (0-dim tensors on the batch's device: no host sync; callers read them on logging
        steps); ``detailed=False`` skips the diagnostic metrics (stage-1 position error by back-projection,
        accuracies), which cost a few percent of a CPU step. The stage-2 crop noise is ``batch["stage2_rand"]``
        ([B, 3] uniform draws, made by the data pipeline) or drawn from ``generator`` on the CPU, then moved, so
        a seed gives the same crops on every device. ``heatmap_norm``: the valid-view counts of the whole global
        batch for the two heatmap terms (data-parallel shards; see ``heatmap_cross_entropy``)."""
        b = batch["batch_size"]
        sigma = self.cfg.render.heatmap_sigma_px
        tp, tm = batch["target_points"], batch["target_mask"]
        bounds1 = as_bounds(self.scene_bounds, b)
        out1, bounds1 = self._stage(self.stage1, batch, bounds1)
        size1 = self.stage1.image_size
        h1 = gaussian_heatmaps(tp, bounds1, size1, sigma, tm)
        valid1 = heatmap_valid(tp, bounds1, size1, tm)
        loss_h1 = heatmap_cross_entropy(out1["heatmap_logits"], h1, valid1,
                                        None if heatmap_norm is None else heatmap_norm[0])
        metrics = {"loss_heatmap1": loss_h1.detach()}
        total = loss_h1
        target = batch["action"][:, :3]
        if self.stage2 is not None:
            rand = batch.get("stage2_rand")
            rand = torch.rand(b, 3, generator=generator) if rand is None else rand
            noise = (rand.to(target.device) * 2 - 1) * self.cfg.render.stage2_noise_m
            bounds2 = zoom_bounds(target + noise, self.cfg.render.stage2_crop_m)
            out2, bounds2 = self._stage(self.stage2, batch, bounds2)
            size2 = self.stage2.image_size
            h2 = gaussian_heatmaps(tp, bounds2, size2, sigma, tm)
            loss_h2 = heatmap_cross_entropy(out2["heatmap_logits"], h2, heatmap_valid(tp, bounds2, size2, tm),
                                            None if heatmap_norm is None else heatmap_norm[1])
            metrics["loss_heatmap2"] = loss_h2.detach()
            total = total + loss_h2
            act = self.stage2.action_logits(out2, target, bounds2)
        else:
            act = self.stage1.action_logits(out1, target, bounds1)
        if self.cfg.color_grounding_loss and self.stage1.grounding is not None and "semantic" in batch:
            stages = [(self.stage1, out1)] + ([(self.stage2, out2)] if self.stage2 is not None else [])
            seen = self.scene_points(batch)     # the points the views show
            loss_g = sum(grounding_loss(net.grounding, out["colors"], seen) for net, out in stages)
            metrics["loss_grounding"] = loss_g.detach()
            total = total + self.cfg.color_grounding_loss * loss_g
        loss_rot = rotation_cross_entropy(act["rotation"], batch["rotation_bins"], self.cfg.rotation_sigma_bins)
        loss_grip = F.cross_entropy(act["gripper"], batch["gripper"])
        loss_coll = F.cross_entropy(act["collision"], batch["collision"])
        total = total + loss_rot + loss_grip + loss_coll
        metrics.update(loss=total.detach(), loss_rotation=loss_rot.detach(), loss_gripper=loss_grip.detach(),
                       loss_collision=loss_coll.detach())
        if not detailed:
            return total, metrics
        with torch.no_grad():
            pos1 = back_project(self._view_scores(out1["heatmap_logits"]), bounds1)
            metrics.update(
                stage1_error_m=(pos1 - target).norm(dim=1).mean(),
                rotation_acc=(act["rotation"].argmax(-1) == batch["rotation_bins"]).float().mean(),
                gripper_acc=(act["gripper"].argmax(-1) == batch["gripper"]).float().mean())
        return total, metrics

    def heatmap_valid_counts(self, batch: dict) -> torch.Tensor:
        """[2] the valid (sample, view) pairs of the two heatmap terms, what ``loss`` divides by: summed over the
        shards of a data-parallel step, they make each shard's loss the global batch's (stage 2's count comes
        from the same noisy crop ``loss`` draws)."""
        b = batch["batch_size"]
        tp, tm = batch["target_points"], batch["target_mask"]
        bounds1 = as_bounds(self.scene_bounds, b)
        n1 = heatmap_valid(tp, bounds1, self.stage1.image_size, tm).float().sum()
        if self.stage2 is None:
            return torch.stack([n1, n1])
        target = batch["action"][:, :3]
        noise = (batch["stage2_rand"].to(target.device) * 2 - 1) * self.cfg.render.stage2_noise_m
        # the renderer's bounds of stage 2: as _stage returns them (as_bounds of the zoomed crops)
        bounds2 = as_bounds(zoom_bounds(target + noise, self.cfg.render.stage2_crop_m), b)
        return torch.stack([n1, heatmap_valid(tp, bounds2, self.stage2.image_size, tm).float().sum()])

    # ------------------------------------------------------------------------------------------ inference
    def _view_scores(self, logits: torch.Tensor) -> torch.Tensor:
        """Heatmap logits [B, V, S, S] -> the per-view scores back-projection sums (``render.view_fusion``):
        probabilities ("sum") or log-probabilities ("product")."""
        flat = logits.flatten(2)
        p = F.log_softmax(flat, -1) if self.cfg.render.view_fusion == "product" else F.softmax(flat, -1)
        return p.view_as(logits)

    @property
    def device(self) -> torch.device:
        return self.scene_bounds.device

    @torch.no_grad()
    def predict_batch(self, batch: dict) -> torch.Tensor:
        """Batch (as from ``collate``, targets unused, on the network's device) -> actions [B, 8] in
        tgm.core.action layout, on the same device."""
        b = batch["batch_size"]
        out1, bounds1 = self._stage(self.stage1, batch, as_bounds(self.scene_bounds, b))
        pos = back_project(self._view_scores(out1["heatmap_logits"]), bounds1)
        if self.stage2 is not None:
            out2, bounds2 = self._stage(self.stage2, batch, zoom_bounds(pos, self.cfg.render.stage2_crop_m))
            pos = back_project(self._view_scores(out2["heatmap_logits"]), bounds2)
            act = self.stage2.action_logits(out2, pos, bounds2)
        else:
            act = self.stage1.action_logits(out1, pos, bounds1)
        euler = _bin_centres(act["rotation"].shape[-1], pos.device)[act["rotation"].argmax(-1)]
        return torch.cat([pos, euler, act["gripper"].argmax(-1, keepdim=True).float(),
                          act["collision"].argmax(-1, keepdim=True).float()], dim=1)

    @torch.no_grad()
    def predict_many(self, clouds: list[tuple], embeddings, proprio=None) -> np.ndarray:
        """B observations in one forward pass: ``clouds`` [(points [N_i, 3], rgb [N_i, 3] uint8[, labels [N_i]
        uint8])], ``embeddings`` [B, 1 + T, D] (or [B, D]), ``proprio`` [B, PROPRIO_DIM] (None: unknown) -> actions
        [B, 8] float32 on the host. Inputs are built on the network's device; the result is copied back once."""
        from tgm.model.batch import PROPRIO_DIM
        from tgm.model.render import pack_clouds

        dev = self.device
        pts, rgb, index = pack_clouds([c[0] for c in clouds], [np.asarray(c[1], np.uint8) for c in clouds])
        b = len(clouds)
        proprio = np.zeros((b, PROPRIO_DIM), np.float32) if proprio is None else np.asarray(proprio, np.float32)
        batch = {"points": pts.to(dev), "rgb": rgb.to(dev), "batch_index": index.to(dev), "batch_size": b,
                 "text": torch.as_tensor(np.asarray(embeddings, np.float32)).to(dev),
                 "proprio": torch.from_numpy(proprio.reshape(b, -1)).to(dev)}
        if clouds and all(len(c) > 2 and c[2] is not None for c in clouds):
            batch["semantic"] = torch.from_numpy(np.concatenate([np.asarray(c[2], np.uint8) for c in clouds])).to(dev)
        if self.training:   # switching modes walks every module: only when needed (callers keep eval mode)
            self.eval()
            try:
                a = self.predict_batch(batch)
            finally:
                self.train()
        else:
            a = self.predict_batch(batch)
        return a.cpu().numpy().astype(np.float32)

    def predict(self, points, rgb, instruction_embedding, gripper_open=None, step=None, labels=None) -> np.ndarray:
        """One observation: points [N, 3], rgb [N, 3] uint8, the instruction's features [1 + T, D] (a pooled
        embedding [D] for a model with ``text_tokens = 0``), the proprioception (gripper open, keyframe actions
        taken so far; None = unknown) and the points' label bits (``MASK_ROBOT``; None = none) -> action [8]."""
        from tgm.model.batch import proprio_features

        cloud = (np.asarray(points, np.float32), rgb) + (() if labels is None else (labels,))
        a = self.predict_many([cloud], np.asarray(instruction_embedding)[None],
                              proprio_features(gripper_open, step)[None])[0]
        assert a.shape == (ACTION_DIM,)
        return a


_BIN_CENTRES: dict = {}


def _bin_centres(k: int, device) -> torch.Tensor:
    """[k] the Euler angle of each rotation bin's centre (tgm.core.action.decode_rotation), on ``device``."""
    key = (k, str(device))
    if key not in _BIN_CENTRES:
        _BIN_CENTRES[key] = torch.from_numpy(decode_rotation(np.arange(k))).float().to(device)
    return _BIN_CENTRES[key]


class CheckpointPolicy:
    """A trained TGM-VLA network behind the evaluator's Policy protocol: observation -> fused point cloud
    (the same fusion, crop and subsampling as the replay) -> two-stage prediction -> Action."""

    needs_observation = True
    name = "tgm"

    @property
    def needs_semantic(self) -> bool:
        """Whether observations must carry the simulator's label bits (the oracle grounding diagnostic)."""
        return self.net.cfg.color_grounding_oracle

    def __init__(self, net: TGMPolicyNet, embeddings: dict, max_points: int = 8192, text_encoder=None,
                 seed: int = 0):
        self.net = net.eval()
        self.embeddings = {k: np.asarray(v, np.float32) for k, v in embeddings.items()}
        self.max_points = max_points
        self.text_encoder = text_encoder
        self.seed = seed
        self._step = 0

    def reset(self, env_info: dict) -> None:
        self._episode_seed = int(env_info.get("seed") or 0)
        self._step = 0

    def embed(self, instruction: str) -> np.ndarray:
        if instruction not in self.embeddings:
            from tgm.model.text import build_text_encoder, instruction_features

            if self.text_encoder is None:
                self.text_encoder = build_text_encoder(self.net.cfg)
            self.embeddings[instruction] = instruction_features(self.text_encoder, [instruction],
                                                                self.net.cfg.text_tokens)[0].cpu().numpy()
        return self.embeddings[instruction]

    def _cloud(self, observation: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The observation's fused, cropped and subsampled cloud (the replay's), seeded by (seed, episode, step),
        with the robot's label bits where the observation has its mask."""
        from tgm.core.pointcloud import stacked_cloud

        if self.net.cfg.robot_points == "drop" and observation.get("robot") is None:
            raise ValueError("this policy leaves the robot's points out (model.robot_points = 'drop'): the "
                             "observation needs the cameras' robot masks ('robot' [C,H,W], TgmEnv's <camera>_robot)")
        rng = np.random.default_rng([self.seed, self._episode_seed, self._step])
        return stacked_cloud(observation, self.max_points, rng)

    def act(self, observation: dict, instruction: str):
        from tgm.core.action import Action

        xyz, rgb, labels = self._cloud(observation)
        step = self._step
        self._step += 1
        return Action.from_array(self.net.predict(xyz, rgb, self.embed(instruction),
                                                  gripper_open=observation.get("gripper_open"), step=step,
                                                  labels=labels))

    def act_batch(self, observations: list[dict], instructions: list[str]) -> np.ndarray:
        """Independent observations (each the first of its episode, seed 0: what a served model answers) in one
        forward pass -> actions [B, 8] float32."""
        from tgm.model.batch import proprio_features

        clouds, proprio = [], []
        for obs in observations:
            self.reset({"seed": 0})
            clouds.append(self._cloud(obs))
            proprio.append(proprio_features(obs.get("gripper_open"), 0))
        emb = np.stack([self.embed(t) for t in instructions])
        return self.net.predict_many(clouds, emb, np.stack(proprio))


def load_checkpoint_policy(path, max_points: int | None = None, device: str | None = "cpu") -> CheckpointPolicy:
    """Load a policy folder written by training (``tgm.model.policy_folder``; never unpickles) onto ``device``
    ("cpu", "cuda", "cuda:1", ...; "auto" or None: CUDA when there is one). A training run folder (with
    ``policy/``) works too."""
    from tgm.model.policy_folder import read_policy_folder

    if device in (None, "auto"):
        device = "cuda" if torch.cuda.is_available() else "cpu"
    net, embeddings, meta = read_policy_folder(path, device)
    mp = max_points or meta["config"].get("replay", {}).get("max_points", 8192)
    return CheckpointPolicy(net, embeddings, max_points=mp)
