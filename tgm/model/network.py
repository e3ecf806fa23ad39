"""One stage of the policy network: the multi-view transformer of Fig. 2 with its heatmap and action heads.

views (RGB + second colour stream, each with depth/coords/occupancy) -> shared encoder + stream fusion ->
low-resolution tokens of every view plus language tokens (the pooled instruction embedding projected to a few
tokens, and the text encoder's per-token features, padding masked) -> transformer layers that alternate
attention within each view and across views (as in RVT) -> an upsampling UNet decoder with skips, FiLM-conditioned
on the instruction (pooled embedding plus an attention pool over its tokens) -> one heatmap per view. Rotation
(72 bins x 3 axes), gripper open (2) and ignore-collisions (2) come from decoder features sampled at a 3D
location's projection in every view plus pooled view features. Optional (``model.color_grounding``): colours read
from the instruction's tokens, matched against every pixel, added to every encoder scale (``ColorGrounding``).
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from tgm.core.action import ROTATION_BINS
from tgm.core.types import MASK_NAMED
from tgm.model.batch import PROPRIO_DIM
from tgm.model.color_inversion import STREAM_CHANNELS, ColorInversionBranch
from tgm.model.encoders import ConvBlock, build_vision_encoder
from tgm.model.render import RenderedViews, world_to_pixel

N_VIEWS = 3


class MultiViewTransformer(nn.Module):
    """Transformer over per-view tokens and language tokens; even layers attend within a view (each view's tokens
    plus the language tokens), odd layers across all views."""

    def __init__(self, dim: int, heads: int, layers: int, tokens_per_view: int, n_lang: int):
        super().__init__()
        self.n_lang = n_lang
        self.pos = nn.Parameter(torch.zeros(1, N_VIEWS, tokens_per_view, dim))
        self.view_embed = nn.Parameter(torch.zeros(1, N_VIEWS, 1, dim))
        nn.init.trunc_normal_(self.pos, std=0.02)
        nn.init.trunc_normal_(self.view_embed, std=0.02)
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout=0.0, activation="gelu", batch_first=True,
                                       norm_first=True) for _ in range(layers))

    def forward(self, tokens: torch.Tensor, lang: torch.Tensor, lang_mask: torch.Tensor | None = None) -> torch.Tensor:
        """tokens [B, V, L, D], lang [B, T, D] (``lang_mask`` [B, T], True = a real token) -> tokens [B, V, L, D]."""
        b, v, l, d = tokens.shape
        x = tokens + self.pos + self.view_embed
        t = lang.shape[1]
        if lang_mask is None:
            lang_mask = torch.ones(b, t, dtype=torch.bool, device=tokens.device)
        pad_view = torch.cat([~lang_mask, lang_mask.new_zeros(b, l)], dim=1)            # True = ignore
        pad_view = pad_view.repeat_interleave(v, dim=0)
        pad_all = torch.cat([~lang_mask, lang_mask.new_zeros(b, v * l)], dim=1)
        for i, layer in enumerate(self.layers):
            if i % 2 == 0:   # within each view: fold views into the batch, each with its own copy of the language
                seq = torch.cat([lang.unsqueeze(1).expand(b, v, t, d), x], dim=2).reshape(b * v, t + l, d)
                out = layer(seq, src_key_padding_mask=pad_view).reshape(b, v, t + l, d)
                lang = out[:, :, :t].mean(dim=1)
                x = out[:, :, t:]
            else:            # across views: one sequence of all views' tokens and the language
                seq = torch.cat([lang, x.reshape(b, v * l, d)], dim=1)
                out = layer(seq, src_key_padding_mask=pad_all)
                lang = out[:, :t]
                x = out[:, t:].reshape(b, v, l, d)
        return x


class ColorGrounding(nn.Module):
    """A direct path from the instruction's colour words to the views' pixels: ``k`` attention pools over the
    instruction's tokens each give an RGB colour and a sharpness; each pixel's match (a Gaussian of its RGB
    distance, 0 where empty) is max-pooled to every encoder scale and added through a 1x1 conv. Without it the
    words meet the pixels only through FiLM and the transformer's low-resolution tokens."""

    def __init__(self, k: int, widths, teacher: bool = False):
        super().__init__()
        self.teacher = teacher
        self.query = nn.Parameter(torch.randn(k, widths[-1]) * 0.02)
        self.color = nn.Linear(widths[-1], 3)
        self.log_sharpness = nn.Parameter(torch.full((k,), 3.0))
        self.proj = nn.ModuleList(nn.Conv2d(k, w, 1) for w in widths)

    def colors(self, tok: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """``tok`` [B, T, W] word features (``mask`` [B, T], True = a real token) -> the colours read [B, K, 3]."""
        score = torch.einsum("btw,kw->bkt", tok, self.query)
        if mask is not None:
            score = score.masked_fill(~mask[:, None], float("-inf"))
        words = torch.softmax(score, dim=-1).nan_to_num(0.0) @ tok                  # [B, K, W]
        return torch.sigmoid(self.color(words))

    def match(self, rgb: torch.Tensor, colors: torch.Tensor) -> torch.Tensor:
        """``rgb`` [..., 3] in 0..1 against ``colors`` [..., K, 3] broadcast -> matches [..., K] in 0..1."""
        return torch.exp(-self.log_sharpness.exp() * (rgb.unsqueeze(-2) - colors).square().sum(-1))

    def forward(self, views: RenderedViews, colors: torch.Tensor, feats: list[torch.Tensor]) -> list[torch.Tensor]:
        """``colors`` [B, K, 3] (from ``colors``), ``feats`` per scale [B*V, w, s, s] -> the features with the maps
        added."""
        b, v, _, s, _ = views.rgb.shape
        rgb = views.rgb.permute(0, 1, 3, 4, 2)                                       # [B, V, S, S, 3]
        match = self.match(rgb, colors[:, None, None, None]) * views.occupancy[:, :, 0, ..., None]
        first = views.named[:, :, 0, ..., None] if views.named is not None else None    # the oracle's mask
        if self.teacher:        # the read's match thresholded, replaced by the mask where a sample has one (>= 0)
            hard = (match[..., :1] > 0.5).float()
            first = hard if first is None else torch.where(first >= 0, first, hard)
        if first is not None:
            match = torch.cat([first, match[..., 1:]], dim=-1)
        match = match.permute(0, 1, 4, 2, 3).reshape(b * v, -1, s, s)
        return [f + proj(F.adaptive_max_pool2d(match, f.shape[-2:])) for f, proj in zip(feats, self.proj)]


def grounding_loss(grounding: ColorGrounding, colors: torch.Tensor, batch: dict) -> torch.Tensor:
    """Balanced binary cross-entropy of the first colour's match on every point against the named object's mask
    (``batch["semantic"]``), averaged over the samples whose mask has points; 0 where none has.

    A point's term depends only on its sample, its RGB and its mask bit, and a cloud has few distinct colours
    (flat-shaded meshes: about 130 of 11,000 points a sample in quick's batches, benchmarks/train_step_ab.py), so
    the sum runs over those triples weighted by their counts: the same loss as point by point."""
    bi, sem = batch["batch_index"], (batch["semantic"] & MASK_NAMED) > 0
    rgb = batch["rgb"].long()
    key = (bi.long() << 25) | (sem.long() << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    key, count = torch.unique(key, return_counts=True)
    bi, sem, count = key >> 25, ((key >> 24) & 1).bool(), count.to(colors.dtype)
    n = colors.new_zeros(colors.shape[0])
    n_pos = n.index_add(0, bi, count * sem)
    has = n_pos > 0
    keep = has[bi]                           # only the points of samples with a mask (the others weigh 0)
    key, bi, sem, count = key[keep], bi[keep], sem[keep], count[keep]
    urgb = torch.stack([(key >> s) & 255 for s in (16, 8, 0)], dim=1).to(colors.dtype) / 255.0
    m = grounding.match(urgb, colors[bi, :1])[..., 0].clamp(1e-4, 1 - 1e-4)
    pos = n.index_add(0, bi, -m.log() * (count * sem)) / n_pos.clamp(min=1)
    neg = n.index_add(0, bi, -(1 - m).log() * (count * ~sem)) / n.index_add(0, bi, count * ~sem).clamp(min=1)
    return (pos + neg).sum() / has.float().sum().clamp(min=1)


class StageNet(nn.Module):
    """Views + instruction embedding -> per-view heatmap logits and features for the action head."""

    def __init__(self, cfg, image_size: int, text_dim: int):
        super().__init__()
        widths = list(cfg.widths)
        self.cfg = cfg
        self.image_size = image_size
        # the stem stride applies to the scratch encoder; SAM2's maps are resized to strides 1, 2, 4, ...
        stem = int(cfg.stem_stride) if cfg.vision_encoder == "scratch" else 1
        self.stem_stride = stem
        if image_size % (stem << (len(widths) - 1)):
            raise ValueError(f"image size {image_size} must be divisible by {stem << (len(widths) - 1)} "
                             f"(stem stride {stem} x 2^(len(widths) - 1))")
        cond = widths[-1]
        self.cond = nn.Sequential(nn.Linear(text_dim, cond), nn.GELU(), nn.Linear(cond, cond))
        self.lang_tokens = nn.Linear(text_dim, cfg.language_tokens * widths[-1])
        if cfg.text_tokens:   # per-token features: transformer tokens + an attention-pooled FiLM condition
            self.token_proj = nn.Sequential(nn.Linear(text_dim, widths[-1]), nn.LayerNorm(widths[-1]))
            self.token_query = nn.Parameter(torch.zeros(widths[-1]))
            self.token_cond = nn.Linear(widths[-1], cond)
        # proprioception features used (tgm.model.batch.proprio_features: gripper open first, then the step)
        self.proprio_dim = {"none": 0, "gripper": 1, "gripper_step": PROPRIO_DIM}[cfg.proprio]
        if self.proprio_dim:
            self.proprio_cond = nn.Linear(self.proprio_dim, cond)
            self.proprio_tokens = nn.Linear(self.proprio_dim, widths[-1])
        encoder = build_vision_encoder(cfg, STREAM_CHANNELS, cond)
        self.branch = ColorInversionBranch(encoder, cfg.color_stream, cfg.stream_fusion)
        low = image_size // (stem << (len(widths) - 1))
        self.transformer = MultiViewTransformer(widths[-1], cfg.transformer_heads, cfg.transformer_layers,
                                                low * low, cfg.language_tokens)
        # the upsampling head: UNet decoder with skip connections from the fused encoder features
        # (the coarser map is projected to the skip's width and added: cheaper than concatenation on a CPU)
        self.lateral = nn.ModuleList(nn.Conv2d(widths[i + 1], widths[i], 1)
                                     for i in reversed(range(len(widths) - 1)))
        self.up = nn.ModuleList(ConvBlock(widths[i], widths[i], 1, cond) for i in reversed(range(len(widths) - 1)))
        # the heatmap at full view resolution: a 1x1 conv to stem^2 channels, then pixel shuffle (sub-pixel
        # logits learned from the stem-resolution features; no convolution runs at full resolution)
        self.heatmap = nn.Conv2d(widths[0], stem * stem, 1)
        # the features at the location: a patch x patch window of decoder features (one feature pixel apart) per
        # view, so the head sees the local shape (a handle's direction for the yaw), not one pixel's features only
        self.patch = int(cfg.action_patch)
        feat = N_VIEWS * (widths[0] * self.patch ** 2 + widths[-1])
        self.action_mlp = nn.Sequential(nn.Linear(feat + cond, 256), nn.GELU(),
                                        nn.Linear(256, 3 * ROTATION_BINS + 2 + 2))
        self.grounding = ColorGrounding(int(cfg.color_grounding), widths, bool(cfg.color_grounding_teacher)) \
            if cfg.color_grounding else None

    def forward(self, views: RenderedViews, text: torch.Tensor, proprio: torch.Tensor | None = None) -> dict:
        """``text``: instruction features [B, 1 + T, D] (``tgm.model.text.instruction_features``: pooled row,
        then token rows, zero rows = padding), or pooled embeddings [B, D] for ``text_tokens = 0``."""
        if text.dim() == 2:
            text = text[:, None]
        b = text.shape[0]
        widths = list(self.cfg.widths)
        pooled = text[:, 0]
        cond = self.cond(pooled)                                                # [B, C]
        lang = self.lang_tokens(pooled).reshape(b, self.cfg.language_tokens, widths[-1])
        lang_mask = None
        tok, mask = lang[:, :1], None               # the grounding's words without token features: the pooled row
        if self.cfg.text_tokens:
            raw = text[:, 1:1 + self.cfg.text_tokens]
            if raw.shape[1] == 0:
                raise ValueError(f"model.text_tokens={self.cfg.text_tokens} needs token features; got pooled "
                                 "embeddings only (use tgm.model.text.instruction_features)")
            mask = raw.abs().sum(-1) > 0                                        # [B, T]
            tok = self.token_proj(raw)                                          # [B, T, W]
            score = (tok @ self.token_query).masked_fill(~mask, float("-inf"))
            att = torch.softmax(score, dim=1).nan_to_num(0.0)
            cond = cond + self.token_cond((att.unsqueeze(-1) * tok).sum(1))
            lang = torch.cat([lang, tok], dim=1)
            lang_mask = torch.cat([mask.new_ones(b, self.cfg.language_tokens), mask], dim=1)
        if self.proprio_dim:
            if proprio is None:                                                 # unknown state: zeros
                proprio = text.new_zeros(b, PROPRIO_DIM)
            proprio = proprio[:, :self.proprio_dim]
            cond = cond + self.proprio_cond(proprio)
        cond_v = cond.repeat_interleave(N_VIEWS, dim=0)                          # [B*V, C]
        feats = self.branch(views, cond_v)                                       # per scale [B*V, w, s, s]
        colors = None
        if self.grounding is not None:
            colors = self.grounding.colors(tok, mask)
            feats = self.grounding(views, colors, feats)
        low = feats[-1]
        s = low.shape[-1]
        tokens = low.reshape(b, N_VIEWS, widths[-1], s * s).transpose(2, 3)
        if self.proprio_dim:
            lang = lang + self.proprio_tokens(proprio).unsqueeze(1)
        tokens = self.transformer(tokens, lang, lang_mask)
        x = tokens.transpose(2, 3).reshape(b * N_VIEWS, widths[-1], s, s)
        pooled = x.amax(dim=(-1, -2)).reshape(b, N_VIEWS * widths[-1])
        for lateral, block, skip in zip(self.lateral, self.up, reversed(feats[:-1])):
            x = F.interpolate(lateral(x), scale_factor=2, mode="bilinear", align_corners=False)
            x = block(x + skip, cond_v)
        logits = self.heatmap(x)
        if self.stem_stride > 1:
            logits = F.pixel_shuffle(logits, self.stem_stride)
        logits = logits.reshape(b, N_VIEWS, self.image_size, self.image_size)
        return {"heatmap_logits": logits, "features": x, "pooled": pooled, "cond": cond, "colors": colors}

    def action_logits(self, out: dict, location: torch.Tensor, bounds: torch.Tensor) -> dict:
        """Rotation/gripper/collision logits from the features at ``location`` [B, 3] (world) in each view."""
        b = location.shape[0]
        size = self.image_size
        uv = world_to_pixel(location[:, None], bounds[:, None], size)[:, 0]      # [B, V, 2] pixels
        step = (torch.arange(self.patch, dtype=uv.dtype, device=uv.device) - (self.patch - 1) / 2) * self.stem_stride
        offs = torch.stack(torch.meshgrid(step, step, indexing="xy"), dim=-1).reshape(1, 1, -1, 2)  # [1, 1, P*P, 2]
        pix = uv[:, :, None, :] + offs                                           # [B, V, P*P, 2]
        grid = (pix / size * 2 - 1).reshape(b * N_VIEWS, 1, -1, 2)               # align_corners=False coords
        local = F.grid_sample(out["features"], grid, mode="bilinear", align_corners=False)
        local = local.reshape(b, -1)
        h = self.action_mlp(torch.cat([local, out["pooled"], out["cond"]], dim=1))
        r = 3 * ROTATION_BINS
        return {"rotation": h[:, :r].reshape(b, 3, ROTATION_BINS), "gripper": h[:, r:r + 2],
                "collision": h[:, r + 2:r + 4]}
