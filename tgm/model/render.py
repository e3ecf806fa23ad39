"""Orthographic point renderer: top, front and side views of the fused point cloud (Fig. 2, Sec. III-B).

The cloud is cropped to the scene bounds, normalised into the unit cube and z-buffered into three orthographic
views on a black background (nearest point wins). Each view carries RGB (0..1), depth (normalised distance from
the view plane, 0 where empty), the normalised xyz of the winning point (0 where empty) and an occupancy mask.
The colour-inversion stream of Sec. III-B (each point's colour replaced by 255 - RGB, background still black)
comes from the same z-buffer: the winning point is the same, only its colour differs, so it costs one gather.

Conventions, in normalised cube coordinates ``n = (p - min) / (max - min)`` in [0, 1]:

====== ====================== ================ ================ ===========================
view   looks along            column (u)       row (v)          depth (distance from plane)
====== ====================== ================ ================ ===========================
top    -z (from above)        x                1 - y            1 - z
front  -x (from +x, robot     y                1 - z            1 - x
       faces the camera)
side   +y (from -y)           x                1 - z            y
====== ====================== ================ ================ ===========================

Pixel (u, v) continuous coordinates are ``u = col * S``, ``v = row * S``; the integer pixel is ``floor`` and a
pixel's centre is at ``+0.5``. Everything is vectorised: one ``scatter_reduce('amin')`` over packed int64 keys
``(quantised depth << 32) | global point index`` for all clouds and all views at once.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch

# A 0.9 m cube in metres; table top at z = 0 (the scene frame of tgm.sim).
from tgm.core.bounds import ACTION_BOUNDS, SCENE_BOUNDS

VIEWS = ("top", "front", "side")

# For each view: (axis for u, flip u?), (axis for v, flip v?), (axis for depth, flip depth?). "flip" means 1 - n.
_VIEW_AXES = {
    "top": ((0, False), (1, True), (2, True)),
    "front": ((1, False), (2, True), (0, True)),
    "side": ((0, False), (2, True), (1, False)),
}
_DEPTH_BITS = 20                  # 1e-6 of the cube: far below a pixel, so ties are only exact duplicates
_INDEX_BITS = 32
_EMPTY = torch.iinfo(torch.int64).max
_OUTSIDE = (1 << 62) | ((1 << _INDEX_BITS) - 1)


class RenderedViews(NamedTuple):
    """Per-view images, all ``[B, V, C, S, S]`` float32 (``occupancy`` has C = 1, ``depth`` C = 1)."""

    rgb: torch.Tensor               # 0..1, black where empty
    inverted_rgb: torch.Tensor | None   # (255 - RGB) / 255 on points, black where empty; None if not asked
    depth: torch.Tensor             # normalised distance from the view plane, 0 where empty
    coords: torch.Tensor            # normalised xyz of the winning point, 0 where empty
    occupancy: torch.Tensor         # 1 where a point landed
    bounds: torch.Tensor            # [B, 6] the cube each sample was rendered in
    named: torch.Tensor | None = None   # [B, V, 1, S, S] 1 where the winning point is the named object's

    def geometry(self) -> torch.Tensor:
        """Depth, coordinates and occupancy stacked: ``[B, V, 5, S, S]``."""
        return torch.cat([self.depth, self.coords, self.occupancy], dim=2)


def as_bounds(bounds, batch_size: int, device=None) -> torch.Tensor:
    """A 6-tuple, a [6] tensor or a [B, 6] tensor -> [B, 6] float32."""
    b = torch.as_tensor(bounds, dtype=torch.float32, device=device)
    if b.dim() == 1:
        b = b.unsqueeze(0).expand(batch_size, 6)
    if b.shape != (batch_size, 6):
        raise ValueError(f"bounds must be [6] or [{batch_size}, 6], got {tuple(b.shape)}")
    return b


def zoom_bounds(center, side: float) -> torch.Tensor:
    """The cube of edge ``side`` metres around ``center`` ([3] or [B, 3]) -> [B, 6], for the stage-2 crop."""
    c = torch.as_tensor(center, dtype=torch.float32)
    if c.dim() == 1:
        c = c.unsqueeze(0)
    h = side / 2.0
    return torch.cat([c - h, c + h], dim=-1)


def normalise(xyz: torch.Tensor, bounds: torch.Tensor) -> torch.Tensor:
    """World xyz [..., 3] -> unit-cube coordinates, bounds broadcast as [..., 6]."""
    lo, hi = bounds[..., :3], bounds[..., 3:]
    return (xyz - lo) / (hi - lo)


def denormalise(n: torch.Tensor, bounds: torch.Tensor) -> torch.Tensor:
    lo, hi = bounds[..., :3], bounds[..., 3:]
    return lo + n * (hi - lo)


def _view_uvd(n: torch.Tensor, view: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalised coordinates [..., 3] -> (u, v, depth) in [0, 1] for one view."""
    out = []
    for axis, flip in _VIEW_AXES[view]:
        c = n[..., axis]
        out.append(1.0 - c if flip else c)
    return out[0], out[1], out[2]


def world_to_pixel(xyz, bounds=SCENE_BOUNDS, size: int = 64, views: Sequence[str] = VIEWS) -> torch.Tensor:
    """World points [..., 3] -> continuous pixel coordinates ``[..., V, 2]`` as (u, v) = (column, row).

    ``bounds`` is a 6-tuple or a tensor broadcastable against ``xyz[..., :1]`` as ``[..., 6]``. ``floor`` of the
    result is the pixel the renderer puts the point in.
    """
    xyz = torch.as_tensor(xyz, dtype=torch.float32)
    b = torch.as_tensor(bounds, dtype=torch.float32, device=xyz.device)
    n = normalise(xyz, b)
    uv = []
    for view in views:
        u, v, _ = _view_uvd(n, view)
        uv.append(torch.stack([u * size, v * size], dim=-1))
    return torch.stack(uv, dim=-2)


def pixel_to_world(uv, depth, view: str, bounds=SCENE_BOUNDS, size: int = 64) -> torch.Tensor:
    """Inverse of :func:`world_to_pixel` for one view: (u, v) ``[..., 2]`` and normalised depth ``[...]`` -> xyz.

    Use pixel centres (``col + 0.5``) to get the centre of a pixel's column of space.
    """
    uv = torch.as_tensor(uv, dtype=torch.float32)
    depth = torch.as_tensor(depth, dtype=torch.float32)
    b = torch.as_tensor(bounds, dtype=torch.float32, device=uv.device)
    vals = (uv[..., 0] / size, uv[..., 1] / size, depth)
    n = [None, None, None]
    for val, (axis, flip) in zip(vals, _VIEW_AXES[view]):
        n[axis] = 1.0 - val if flip else val
    return denormalise(torch.stack(n, dim=-1), b)


def pack_clouds(points: Sequence, rgb: Sequence) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lists of per-cloud arrays (variable N) -> packed points [sum N, 3], rgb [sum N, 3], batch index [sum N]."""
    pts = [torch.as_tensor(p, dtype=torch.float32).reshape(-1, 3) for p in points]
    cols = [torch.as_tensor(c).reshape(-1, 3) for c in rgb]
    counts = torch.tensor([p.shape[0] for p in pts], dtype=torch.int64)
    batch_index = torch.repeat_interleave(torch.arange(len(pts)), counts)
    return torch.cat(pts), torch.cat(cols), batch_index


def _normalised(points: torch.Tensor, b: torch.Tensor, batch_index, batch_size: int):
    """Each point in its cloud's cube (unit coordinates), and the indices of the points kept, or None for all.

    One cube for all clouds when bounds were one row (expanded, stride 0): decided from the layout, never from the
    values, so the renderer never waits on the device; a materialised [B, 6] gives the same pixels. Per-cloud
    cubes (stage 2) hold a few percent of a cloud: on the CPU only those points are rendered (in order, so ties
    resolve alike)."""
    if not (batch_size > 1 and batch_index is not None and b.stride(0) != 0):
        return (points - b[0, :3]) / (b[0, 3:] - b[0, :3]), None
    bp = b.index_select(0, batch_index)
    n = (points - bp[:, :3]) / (bp[:, 3:] - bp[:, :3])
    if points.device.type != "cpu":
        return n, None
    keep = ((n >= 0) & (n <= 1)).all(dim=1).nonzero().squeeze(1)
    return n[keep], keep


def render_views(points: torch.Tensor, rgb: torch.Tensor, bounds=SCENE_BOUNDS, size: int = 64,
                 batch_index: torch.Tensor | None = None, batch_size: int | None = None,
                 invert: bool = True, views: Sequence[str] = VIEWS, named=None) -> RenderedViews:
    """Z-buffer a batch of clouds into orthographic views.

    ``points`` [N, 3] world xyz and ``rgb`` [N, 3] (uint8 0..255 or float 0..1) are the packed clouds of a batch;
    ``batch_index`` [N] says which cloud each point belongs to (None: one cloud). ``bounds`` is one cube for all
    clouds or [B, 6], one per cloud (the stage-2 zoomed crops). Points outside their cloud's cube are dropped.
    ``named`` [N] (bool or 0/1): a per-point mask carried to the pixels by the same z-buffer (``RenderedViews.named``).
    The returned images are views of [C, B, V, S, S] buffers (not contiguous): the first convolution copies them.
    """
    points = torch.as_tensor(points, dtype=torch.float32)
    device = points.device
    n_pts = points.shape[0]
    if batch_index is not None:
        batch_index = batch_index.to(device=device, dtype=torch.int64)
        if batch_size is None:
            batch_size = int(batch_index.max()) + 1 if n_pts else 1
    batch_size = 1 if batch_size is None else batch_size
    if n_pts >= 1 << _INDEX_BITS:
        raise ValueError("too many points in one render call for the packed key")
    b = as_bounds(bounds, batch_size, device)
    n, keep = _normalised(points, b, batch_index, batch_size)
    if keep is not None:
        rgb, batch_index = torch.as_tensor(rgb)[keep], batch_index[keep]
        named = None if named is None else torch.as_tensor(named)[keep]
        n_pts = n.shape[0]
    # channel-first rows with one zero "dummy point" at index N: empty pixels gather it, so no masking is needed
    n_t = torch.zeros(3, n_pts + 1, device=device)
    n_t[:, :n_pts] = n.t()
    outside = (n_t[:, :n_pts].amin(dim=0) < 0) | (n_t[:, :n_pts].amax(dim=0) > 1)
    # low key bits: the point's index, or for an outside point the flag bit 62 plus all-ones (-> the dummy), so
    # an outside point loses against every inside point and a pixel it alone reaches still reads as empty
    low = torch.arange(n_pts, device=device).masked_fill_(outside, _OUTSIDE)

    n_views, pix = len(views), size * size
    depth_scale = float((1 << _DEPTH_BITS) - 1)
    base = batch_index * (n_views * pix) if (batch_index is not None and batch_size > 1) else None
    slots = torch.empty(n_views, n_pts, dtype=torch.int64, device=device)
    keys = torch.empty(n_views, n_pts, dtype=torch.int64, device=device)
    for vi, view in enumerate(views):                     # three views: a loop over views, never over points
        (au, fu), (av, fv), (ad, fd) = _VIEW_AXES[view]
        rows = n_t[:, :n_pts]
        u = torch.sub(size, rows[au], alpha=size) if fu else rows[au] * size
        v = torch.sub(size, rows[av], alpha=size) if fv else rows[av] * size
        d = torch.sub(depth_scale, rows[ad], alpha=depth_scale) if fd else rows[ad] * depth_scale
        # a point on the far face (n = 1) falls into the last pixel
        col = u.clamp_(0, size - 1).long()
        row = v.clamp_(0, size - 1).long()
        torch.add(col, row, alpha=size, out=slots[vi])
        slots[vi] += vi * pix if base is None else base + vi * pix
        torch.bitwise_or(d.clamp_(0, depth_scale).long() << _INDEX_BITS, low, out=keys[vi])
    zbuf = torch.full((batch_size * n_views * pix,), _EMPTY, dtype=torch.int64, device=device)
    zbuf.scatter_reduce_(0, slots.view(-1), keys.view(-1), reduce="amin", include_self=True)

    winner = (zbuf & ((1 << _INDEX_BITS) - 1)).clamp_(max=n_pts)            # empty -> the dummy point
    occ = (winner < n_pts).float()
    colours = torch.as_tensor(rgb, device=device)
    col_t = torch.zeros(3, n_pts + 1, dtype=colours.dtype, device=device)
    col_t[:, :n_pts] = colours.t()
    # gather first, convert after: there are fewer pixels than points; 1-D gathers per channel are the fastest
    g = torch.empty(6, winner.shape[0], device=device)
    for c in range(3):
        g[c] = col_t[c].index_select(0, winner)
        g[3 + c] = n_t[c].index_select(0, winner)
    if not colours.is_floating_point():
        g[:3] *= 1.0 / 255.0
    depth = ((zbuf >> _INDEX_BITS) & ((1 << _DEPTH_BITS) - 1)).float().mul_(occ / depth_scale)

    def img(t: torch.Tensor) -> torch.Tensor:                                  # [C, P] -> [B, V, C, S, S]
        return t.view(-1, batch_size, n_views, size, size).permute(1, 2, 0, 3, 4)

    inverted = img(occ - g[:3]) if invert else None                          # 1 - rgb on points, 0 elsewhere
    mask = None if named is None else img(torch.cat([torch.as_tensor(named, device=device).float(),
                                                     torch.zeros(1, device=device)]).index_select(0, winner)[None])
    return RenderedViews(img(g[:3]), inverted, img(depth.unsqueeze(0)), img(g[3:]), img(occ.unsqueeze(0)), b, mask)


def view_grid_scores(heatmaps: torch.Tensor) -> torch.Tensor:
    """Back-projection of Sec. III / RVT: per-view heatmaps [B, 3, S, S] (top, front, side) -> scores of the S^3
    grid of voxel centres ``[B, S(x), S(y), S(z)]``, each the sum over views of the heatmap at its projection.

    The three views are axis aligned, so the sum is an outer sum of three planes, with no gather at all.
    """
    top, front, side = heatmaps[:, 0], heatmaps[:, 1], heatmaps[:, 2]
    # top[row = 1 - y, col = x] -> [x, y]; front[row = 1 - z, col = y] -> [y, z]; side[row = 1 - z, col = x] -> [x, z]
    t = top.flip(1).transpose(1, 2)            # [B, x, y]
    f = front.flip(1).transpose(1, 2)          # [B, y, z]
    s = side.flip(1).transpose(1, 2)           # [B, x, z]
    return t[:, :, :, None] + f[:, None, :, :] + s[:, :, None, :]


def back_project(heatmaps: torch.Tensor, bounds, allowed=ACTION_BOUNDS) -> torch.Tensor:
    """Heatmaps [B, 3, S, S] -> the world xyz [B, 3] of the grid voxel with the highest summed score among the
    voxels whose centres lie inside ``allowed`` (the action space: a pose outside it ends an episode as an IK
    failure; None, or a cube with no voxel inside, for all voxels)."""
    bsz, _, size, _ = heatmaps.shape
    b = as_bounds(bounds, bsz, heatmaps.device)
    scores = view_grid_scores(heatmaps)
    if allowed is not None:
        lo, hi = b[:, :3], b[:, 3:]
        centres = lo[:, :, None] + (torch.arange(size, device=b.device) + 0.5)[None, None] * ((hi - lo) / size)[:, :, None]
        a = torch.as_tensor(allowed, dtype=centres.dtype, device=b.device)
        ok = (centres >= a[:3, None]) & (centres <= a[3:, None])                       # [B, 3, S]
        inside = ok[:, 0, :, None, None] & ok[:, 1, None, :, None] & ok[:, 2, None, None, :]
        has = inside.flatten(1).any(1)[:, None, None, None]
        scores = scores.masked_fill(has & ~inside, float("-inf"))
    best = scores.reshape(bsz, -1).argmax(dim=1)
    ix, iy, iz = best // (size * size), (best // size) % size, best % size
    n = (torch.stack([ix, iy, iz], dim=1).float() + 0.5) / size
    return denormalise(n, b)


def gaussian_heatmaps(targets: torch.Tensor, bounds, size: int, sigma: float = 1.5,
                      mask: torch.Tensor | None = None, views: Sequence[str] = VIEWS) -> torch.Tensor:
    """Target heatmaps [B, V, S, S], each view normalised to sum 1.

    ``targets`` [B, K, 3] are world points; with K > 1 (intra-task mixup, Eq. 1) the per-target Gaussians, each
    normalised, add and the sum is renormalised per view: a multi-peak target. ``mask`` [B, K] drops padding.
    A target outside a view contributes nothing; a view with no target inside is uniform (ignored by nobody, but
    it carries no information either; callers mask it via :func:`heatmap_valid`).
    """
    bsz, k, _ = targets.shape
    b = as_bounds(bounds, bsz, targets.device)
    uv = world_to_pixel(targets, b[:, None, :], size, views)                # [B, K, V, 2]
    centres = torch.arange(size, device=targets.device, dtype=torch.float32) + 0.5
    du = centres.view(1, 1, 1, 1, size) - uv[..., 0, None, None]             # [B, K, V, 1, S]
    dv = centres.view(1, 1, 1, size, 1) - uv[..., 1, None, None]             # [B, K, V, S, 1]
    g = torch.exp(-(du ** 2 + dv ** 2) / (2 * sigma ** 2))                   # [B, K, V, S, S]
    inside = ((uv >= 0) & (uv < size)).all(-1).float()                       # [B, K, V]
    g = g / g.sum(dim=(-1, -2), keepdim=True).clamp_min(1e-12) * inside[..., None, None]
    if mask is not None:
        g = g * mask.float()[:, :, None, None, None]
    h = g.sum(dim=1)
    total = h.sum(dim=(-1, -2), keepdim=True)
    uniform = torch.full_like(h, 1.0 / (size * size))
    return torch.where(total > 0, h / total.clamp_min(1e-12), uniform)


def heatmap_valid(targets: torch.Tensor, bounds, size: int, mask: torch.Tensor | None = None,
                  views: Sequence[str] = VIEWS) -> torch.Tensor:
    """[B, V] bool: whether any (unmasked) target projects inside the view."""
    bsz, k, _ = targets.shape
    b = as_bounds(bounds, bsz, targets.device)
    uv = world_to_pixel(targets, b[:, None, :], size, views)
    inside = ((uv >= 0) & (uv < size)).all(-1)
    if mask is not None:
        inside = inside & mask[:, :, None].bool()
    return inside.any(dim=1)
