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
from tgm.model.network import StageNet
from tgm.model.render import (
    as_bounds,
    back_project,
    gaussian_heatmaps,
    heatmap_valid,
    render_views,
    zoom_bounds,
)


def heatmap_cross_entropy(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Cross-entropy over each view's pixels: logits/target [B, V, S, S], target normalised per view; views whose
    target lies outside the rendered cube (``valid`` [B, V] false) do not count."""
    logp = F.log_softmax(logits.flatten(2), dim=-1)
    ce = -(target.flatten(2) * logp).sum(-1)                                   # [B, V]
    w = valid.float()
    return (ce * w).sum() / w.sum().clamp_min(1.0)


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
    def render(self, batch: dict, bounds, size: int):
        return render_views(batch["points"], batch["rgb"], bounds, size, batch_index=batch["batch_index"],
                            batch_size=batch["batch_size"], invert=self.invert)

    def _stage(self, net: StageNet, batch: dict, bounds: torch.Tensor):
        views = self.render(batch, bounds, net.image_size)
        return net(views, batch["text"], batch.get("proprio")), views.bounds

    # ------------------------------------------------------------------------------------------- training
    def loss(self, batch: dict, generator: torch.Generator | None = None,
             detailed: bool = True) -> tuple[torch.Tensor, dict]:
        """Total loss and metrics; ``detailed=False`` skips the diagnostic metrics (stage-1 position error by
        back-projection, accuracies), which cost a few percent of a CPU step."""
        b = batch["batch_size"]
        sigma = self.cfg.render.heatmap_sigma_px
        tp, tm = batch["target_points"], batch["target_mask"]
        bounds1 = as_bounds(self.scene_bounds, b)
        out1, bounds1 = self._stage(self.stage1, batch, bounds1)
        size1 = self.stage1.image_size
        h1 = gaussian_heatmaps(tp, bounds1, size1, sigma, tm)
        loss_h1 = heatmap_cross_entropy(out1["heatmap_logits"], h1, heatmap_valid(tp, bounds1, size1, tm))
        metrics = {"loss_heatmap1": loss_h1.item()}
        total = loss_h1
        target = batch["action"][:, :3]
        if self.stage2 is not None:
            noise = (torch.rand(b, 3, generator=generator) * 2 - 1) * self.cfg.render.stage2_noise_m
            bounds2 = zoom_bounds(target + noise, self.cfg.render.stage2_crop_m)
            out2, bounds2 = self._stage(self.stage2, batch, bounds2)
            size2 = self.stage2.image_size
            h2 = gaussian_heatmaps(tp, bounds2, size2, sigma, tm)
            loss_h2 = heatmap_cross_entropy(out2["heatmap_logits"], h2, heatmap_valid(tp, bounds2, size2, tm))
            metrics["loss_heatmap2"] = loss_h2.item()
            total = total + loss_h2
            act = self.stage2.action_logits(out2, target, bounds2)
        else:
            act = self.stage1.action_logits(out1, target, bounds1)
        loss_rot = rotation_cross_entropy(act["rotation"], batch["rotation_bins"], self.cfg.rotation_sigma_bins)
        loss_grip = F.cross_entropy(act["gripper"], batch["gripper"])
        loss_coll = F.cross_entropy(act["collision"], batch["collision"])
        total = total + loss_rot + loss_grip + loss_coll
        metrics.update(loss=total.item(), loss_rotation=loss_rot.item(), loss_gripper=loss_grip.item(),
                       loss_collision=loss_coll.item())
        if not detailed:
            return total, metrics
        with torch.no_grad():
            pos1 = back_project(F.softmax(out1["heatmap_logits"].flatten(2), -1).view_as(out1["heatmap_logits"]),
                                bounds1)
            metrics.update(
                stage1_error_m=float((pos1 - target).norm(dim=1).mean()),
                rotation_acc=float((act["rotation"].argmax(-1) == batch["rotation_bins"]).float().mean()),
                gripper_acc=float((act["gripper"].argmax(-1) == batch["gripper"]).float().mean()))
        return total, metrics

    # ------------------------------------------------------------------------------------------ inference
    @torch.no_grad()
    def predict_batch(self, batch: dict) -> torch.Tensor:
        """Batch (as from ``collate``, targets unused) -> actions [B, 8] in tgm.core.action layout."""
        b = batch["batch_size"]
        out1, bounds1 = self._stage(self.stage1, batch, as_bounds(self.scene_bounds, b))
        pos = back_project(_probabilities(out1["heatmap_logits"]), bounds1)
        if self.stage2 is not None:
            out2, bounds2 = self._stage(self.stage2, batch, zoom_bounds(pos, self.cfg.render.stage2_crop_m))
            pos = back_project(_probabilities(out2["heatmap_logits"]), bounds2)
            act = self.stage2.action_logits(out2, pos, bounds2)
        else:
            act = self.stage1.action_logits(out1, pos, bounds1)
        euler = torch.from_numpy(decode_rotation(act["rotation"].argmax(-1).numpy())).float()
        return torch.cat([pos, euler, act["gripper"].argmax(-1, keepdim=True).float(),
                          act["collision"].argmax(-1, keepdim=True).float()], dim=1)

    @torch.no_grad()
    def predict(self, points, rgb, instruction_embedding, gripper_open=None, step=None) -> np.ndarray:
        """One observation: points [N, 3], rgb [N, 3] uint8, the instruction's features [1 + T, D] (a pooled
        embedding [D] for a model with ``text_tokens = 0``) and the proprioception (gripper open, keyframe actions
        taken so far; None = unknown) -> action array [8] (float32)."""
        from tgm.model.batch import proprio_features

        pts = torch.as_tensor(np.asarray(points, np.float32))
        batch = {"points": pts, "rgb": torch.as_tensor(np.asarray(rgb, np.uint8)),
                 "batch_index": torch.zeros(len(pts), dtype=torch.int64), "batch_size": 1,
                 "text": torch.as_tensor(np.asarray(instruction_embedding, np.float32))[None],
                 "proprio": torch.from_numpy(proprio_features(gripper_open, step)).reshape(1, -1)}
        if self.training:   # switching modes walks every module: only when needed (callers keep eval mode)
            self.eval()
            try:
                a = self.predict_batch(batch)[0].numpy().astype(np.float32)
            finally:
                self.train()
        else:
            a = self.predict_batch(batch)[0].numpy().astype(np.float32)
        assert a.shape == (ACTION_DIM,)
        return a


def _probabilities(logits: torch.Tensor) -> torch.Tensor:
    return F.softmax(logits.flatten(2), dim=-1).view_as(logits)


class CheckpointPolicy:
    """A trained TGM-VLA network behind the evaluator's Policy protocol: observation -> fused point cloud
    (the same fusion, crop and subsampling as the replay) -> two-stage prediction -> Action."""

    needs_observation = True
    name = "tgm"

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
                                                                self.net.cfg.text_tokens)[0].numpy()
        return self.embeddings[instruction]

    def act(self, observation: dict, instruction: str):
        from tgm.core.action import Action
        from tgm.data.pointcloud import fuse_cameras, subsample

        xyz, rgb = fuse_cameras(observation["rgb"], observation["depth"], observation["intrinsics"],
                                observation["extrinsics"])
        rng = np.random.default_rng([self.seed, self._episode_seed, self._step])
        xyz, rgb = subsample(xyz, rgb, self.max_points, rng)
        step = self._step
        self._step += 1
        return Action.from_array(self.net.predict(xyz, rgb, self.embed(instruction),
                                                  gripper_open=observation.get("gripper_open"), step=step))


def load_checkpoint_policy(path, max_points: int | None = None) -> CheckpointPolicy:
    """Load a policy folder written by training (``model.safetensors``, ``text.safetensors`` with the features of
    every instruction of the trained tasks, ``policy.json``; never unpickles). A training run folder (with
    ``policy/``) works too."""
    import hashlib
    import json
    from pathlib import Path

    from safetensors.torch import load_file

    from tgm.config import ModelConfig

    path = Path(path)
    if (path / "policy").is_dir():
        path = path / "policy"
    meta_path, weights, text = path / "policy.json", path / "model.safetensors", path / "text.safetensors"
    if not (meta_path.exists() and weights.exists() and text.exists()):
        raise FileNotFoundError(f"{path} is not a policy folder (needs policy.json, model.safetensors and "
                                "text.safetensors)")
    try:
        meta = json.loads(meta_path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{meta_path}: not valid JSON ({e})") from None
    for f in (weights, text):   # checksums recorded when the policy was saved (older policies have none)
        want = (meta.get("sha256") or {}).get(f.name)
        if want and hashlib.sha256(f.read_bytes()).hexdigest() != want:
            raise ValueError(f"{f}: checksum differs from {meta_path.name} (truncated or altered)")
    try:
        cfg = ModelConfig.model_validate(meta["config"]["model"])
        net = TGMPolicyNet(cfg, text_dim=meta["text_dim"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_path}: not a policy description ({type(e).__name__}: {e})") from None
    try:
        net.load_state_dict(load_file(str(weights)))
    except Exception as e:  # noqa: BLE001 - safetensors and torch raise their own types
        raise ValueError(f"{weights}: cannot load the weights ({type(e).__name__}: {e})") from None
    try:
        feats = load_file(str(text))["features"].float().numpy()
    except Exception as e:  # noqa: BLE001
        raise ValueError(f"{text}: cannot load the instruction features ({type(e).__name__}: {e})") from None
    embeddings = dict(zip(meta["instructions"], feats))
    mp = max_points or meta["config"].get("replay", {}).get("max_points", 8192)
    return CheckpointPolicy(net, embeddings, max_points=mp)
