"""Vision encoders: one view image -> multi-scale feature maps, either trained from scratch or SAM2's.

A small UNet-style conv encoder trained from scratch (the default, it trains on a laptop CPU), or the SAM2 image
encoder the paper uses, loaded from a local checkpoint. Both map one view image to multi-scale feature maps
(strides 1, 2, 4, 8 with ``ModelConfig.widths`` channels), so the rest of the network does not know which one it
has. The colour-inversion branch that feeds them two streams is ``tgm.model.color_inversion``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


class FiLM(nn.Module):
    """Feature-wise affine modulation by the language embedding: (1 + gamma) * x + beta, zero-initialised so an
    untrained FiLM is the identity."""

    def __init__(self, cond_dim: int, channels: int):
        super().__init__()
        self.proj = nn.Linear(cond_dim, 2 * channels)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        if cond is None:
            return x
        gamma, beta = self.proj(cond).unsqueeze(-1).unsqueeze(-1).chunk(2, dim=1)
        return x * (1 + gamma) + beta


def _groups(c: int) -> int:
    return max(1, min(8, c // 4))


class ConvBlock(nn.Module):
    """conv3x3 (optionally strided) - GroupNorm - FiLM - GELU: one convolution per block, not a classic UNet
    block's two (the second costs step time for no measured gain at our image sizes)."""

    def __init__(self, cin: int, cout: int, stride: int = 1, cond_dim: int | None = None):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.norm = nn.GroupNorm(_groups(cout), cout)
        self.film = FiLM(cond_dim, cout) if cond_dim else None

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        h = self.norm(self.conv(x))
        if self.film is not None:
            h = self.film(h, cond)
        return F.gelu(h)


class VisionEncoder(nn.Module):
    """Interface: ``forward(images [n, C, S, S], cond [n, cond_dim] | None) -> [f1, f2, f4, f8]`` feature maps at
    strides s, 2s, 4s, 8s (s = ``stem_stride``, 1 or 2) with ``widths`` channels."""

    widths: list[int]
    stem_stride: int = 1


class ScratchEncoder(VisionEncoder):
    """The default: a UNet down-path trained from scratch, shared by the views and by the two colour streams."""

    def __init__(self, in_channels: int, widths: Sequence[int], cond_dim: int | None = None, stem_stride: int = 1):
        super().__init__()
        self.widths = list(widths)
        self.stem_stride = int(stem_stride)
        strides = [self.stem_stride] + [2] * (len(widths) - 1)
        chans = [in_channels] + self.widths
        self.blocks = nn.ModuleList(ConvBlock(chans[i], chans[i + 1], strides[i], cond_dim)
                                    for i in range(len(widths)))

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> list[torch.Tensor]:
        feats = []
        for block in self.blocks:
            x = block(x, cond)
            feats.append(x)
        return feats


class SAM2Encoder(VisionEncoder):
    """The paper's visual encoder: SAM2's Hiera image encoder with its FPN neck, from a local checkpoint.

    The colour channels (first three) go through SAM2 at its native 1024 px input; its stride 4/8/16 FPN maps
    are resized to the view's strides 1/2/4/8 and projected to ``widths``. Geometry channels (depth, coordinates,
    occupancy) are not SAM2 inputs; a small conv stem encodes them and is added at every scale. Needs the
    ``sam2`` package and a checkpoint (e.g. ``sam2.1_hiera_tiny.pt``); not exercised on the CPU machine.
    """

    def __init__(self, checkpoint: str, in_channels: int, widths: Sequence[int],
                 config_name: str = "configs/sam2.1/sam2.1_hiera_t.yaml", freeze: bool = True,
                 device: str = "cpu"):
        super().__init__()
        try:
            from sam2.build_sam import build_sam2
        except ImportError as e:  # pragma: no cover - optional dependency
            raise ImportError("vision_encoder='sam2' needs the `sam2` package (pip install sam2) and a local "
                              "checkpoint path in model.sam2_checkpoint") from e
        if not checkpoint or not Path(checkpoint).exists():
            raise FileNotFoundError(f"SAM2 checkpoint not found: {checkpoint!r}")
        sam = build_sam2(config_name, checkpoint, device=device, mode="eval")
        self.backbone = sam.image_encoder
        if freeze:
            for p in self.backbone.parameters():
                p.requires_grad_(False)
        self.widths = list(widths)
        d = self.backbone.neck.d_model
        self.proj = nn.ModuleList(nn.Conv2d(d, w, 1) for w in self.widths)
        self.geometry = ScratchEncoder(in_channels - 3, self.widths) if in_channels > 3 else None
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None) -> list[torch.Tensor]:
        size = x.shape[-1]
        rgb = F.interpolate(x[:, :3], size=1024, mode="bilinear", align_corners=False)
        out = self.backbone((rgb - self.mean) / self.std)
        fpn = out["backbone_fpn"]                         # strides 4, 8, 16 (and 32 for some configs)
        feats = []
        for i, proj in enumerate(self.proj):
            src = fpn[min(i, len(fpn) - 1)]
            feats.append(proj(F.interpolate(src, size=size >> i, mode="bilinear", align_corners=False)))
        if self.geometry is not None:
            feats = [f + g for f, g in zip(feats, self.geometry(x[:, 3:], cond))]
        return feats


def build_vision_encoder(cfg, in_channels: int, cond_dim: int | None) -> VisionEncoder:
    if cfg.vision_encoder == "scratch":
        return ScratchEncoder(in_channels, cfg.widths, cond_dim, cfg.stem_stride)
    if cfg.vision_encoder == "sam2":
        return SAM2Encoder(cfg.sam2_checkpoint, in_channels, cfg.widths, cfg.sam2_config)
    raise ValueError(f"unknown vision encoder {cfg.vision_encoder!r}")
