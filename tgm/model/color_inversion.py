"""The colour inversion branch (Fig. 2, Sec. III-B): two colour streams through one shared encoder, fused after.

The RGB stream and a second stream (the inverted RGB views for CIB, the depth image replicated to three channels
for the depth-branch ablation) go *separately* through the same shared encoder and their features are fused
after encoding (concat + 1x1 conv per scale: ``model.stream_fusion="all_scales"``, the default). Inverted RGB as
extra input channels of one encoder would be a different design (a first convolution can compute 255 - x itself);
the paper's claim is about encoder features of dark patches, so the streams must be encoded apart.
"""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from tgm.model.encoders import ScratchEncoder, VisionEncoder
from tgm.model.render import RenderedViews

GEOMETRY_CHANNELS = 5           # depth, xyz coordinates, occupancy
STREAM_CHANNELS = 3 + GEOMETRY_CHANNELS


def color_streams(views: RenderedViews, color_stream: str) -> list[torch.Tensor]:
    """The encoder inputs, each ``[B * V, 8, S, S]``: colour (3) + geometry (5).

    ``"invert"``: RGB stream and inverted-RGB stream (CIB); ``"depth"``: RGB stream and the depth image replicated
    to three channels (the depth-branch ablation); ``"none"``: the RGB stream alone.
    """
    b, v, _, s, _ = views.rgb.shape
    geo = views.geometry()
    streams = [torch.cat([views.rgb, geo], dim=2)]
    if color_stream == "invert":
        if views.inverted_rgb is None:
            raise ValueError("color_stream='invert' needs views rendered with invert=True")
        streams.append(torch.cat([views.inverted_rgb, geo], dim=2))
    elif color_stream == "depth":
        streams.append(torch.cat([views.depth.expand(-1, -1, 3, -1, -1), geo], dim=2))
    elif color_stream != "none":
        raise ValueError(f"unknown color_stream {color_stream!r}; valid: invert, depth, none")
    return [x.reshape(b * v, STREAM_CHANNELS, s, s) for x in streams]


class StreamFusion(nn.Module):
    """Fuses the per-scale features of the two colour streams after encoding: concat + 1x1 conv (+ GELU)."""

    def __init__(self, widths: Sequence[int], n_streams: int):
        super().__init__()
        self.n_streams = n_streams
        self.fuse = nn.ModuleList(nn.Conv2d(n_streams * w, w, 1) for w in widths) if n_streams > 1 else None

    def forward(self, per_stream: list[list[torch.Tensor]]) -> list[torch.Tensor]:
        if self.fuse is None:
            return per_stream[0]
        return [F.gelu(conv(torch.cat(fs, dim=1))) for conv, fs in zip(self.fuse, zip(*per_stream))]


class ColorInversionBranch(nn.Module):
    """Encodes every stream with the one shared encoder and fuses the features.

    ``fusion="all_scales"`` (the default, the paper's design): the whole encoder (shared weights, as SAM2 is shared
    in the paper) runs on each stream and the fusion module combines the encoded features at every scale the
    network reads (the lowest one feeds the transformer, the others the decoder's skips); twice the encoder's
    cost. ``fusion="stem"`` (cheaper, close to early fusion): only the encoder's first block runs on each stream
    separately, the two stems' features are fused (concat + 1x1 conv) and the rest of the encoder runs once on the
    fused map. Either way the streams are never stacked as input channels of one convolution. The depth branch
    uses the same design with depth in place of the inverted view. Encoders without a separable stem (SAM2)
    always use ``all_scales``.
    """

    def __init__(self, encoder: VisionEncoder, color_stream: str, fusion: str = "all_scales"):
        super().__init__()
        self.encoder = encoder
        self.color_stream = color_stream
        self.n_streams = 1 if color_stream == "none" else 2
        self.fusion_mode = fusion if isinstance(encoder, ScratchEncoder) else "all_scales"
        widths = encoder.widths[:1] if self.fusion_mode == "stem" else encoder.widths
        self.fusion = StreamFusion(widths, self.n_streams)

    def forward(self, views: RenderedViews, cond: torch.Tensor | None) -> list[torch.Tensor]:
        streams = color_streams(views, self.color_stream)
        n = streams[0].shape[0]
        x = torch.cat(streams, dim=0)                           # shared weights: one pass over both streams
        k = len(streams)
        c = None if cond is None else cond.repeat(k, 1)
        if self.fusion_mode == "stem":
            stem = self.encoder.blocks[0](x, c)
            h = self.fusion([[stem[i * n:(i + 1) * n]] for i in range(k)])[0]
            feats = [h]
            for block in self.encoder.blocks[1:]:
                h = block(h, cond)
                feats.append(h)
            return feats
        feats = self.encoder(x, c)
        per_stream = [[f[i * n:(i + 1) * n] for f in feats] for i in range(k)]
        return self.fusion(per_stream)
