import numpy as np
import pytest
import torch

from tgm.core.bounds import SCENE_BOUNDS
from tgm.model.render import (
    back_project,
    gaussian_heatmaps,
    pack_clouds,
    pixel_to_world,
    render_views,
    world_to_pixel,
    zoom_bounds,
)

torch.set_num_threads(1)
UNIT = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)


def _pix(views, b, v, row, col):
    return views.rgb[b, v, :, row, col]


def test_point_lands_in_expected_pixel_of_each_view():
    # x = 0.1, y = 0.3, z = 0.7 in the unit cube at 10 px:
    # top (u=x, v=1-y) -> col 1, row 7; front (u=y, v=1-z) -> col 3, row 3; side (u=x, v=1-z) -> col 1, row 3
    pts = torch.tensor([[0.1 + 1e-3, 0.3 + 1e-3, 0.7 + 1e-3]])
    rgb = torch.tensor([[200, 100, 50]], dtype=torch.uint8)
    out = render_views(pts, rgb, UNIT, size=10)
    expected = {0: (6, 1), 1: (2, 3), 2: (2, 1)}  # (row, col); 1 - 0.301 = 0.699 -> row 6, 1 - 0.701 -> row 2
    for v, (row, col) in expected.items():
        occ = out.occupancy[0, v, 0]
        assert occ.sum() == 1
        assert occ[row, col] == 1, f"view {v}: point at {torch.nonzero(occ).tolist()}"
        assert torch.allclose(_pix(out, 0, v, row, col), torch.tensor([200, 100, 50]) / 255.0)
        assert torch.allclose(out.coords[0, v, :, row, col], pts[0], atol=1e-6)
    # depth = distance from each view plane: top 1 - z, front 1 - x, side y
    assert out.depth[0, 0, 0, 6, 1] == pytest.approx(1 - 0.701, abs=1e-5)
    assert out.depth[0, 1, 0, 2, 3] == pytest.approx(1 - 0.101, abs=1e-5)
    assert out.depth[0, 2, 0, 2, 1] == pytest.approx(0.301, abs=1e-5)
    # world_to_pixel agrees with the renderer
    uv = world_to_pixel(pts, UNIT, 10)[0]
    for v, (row, col) in expected.items():
        assert (int(uv[v, 0]), int(uv[v, 1])) == (col, row)


def test_world_pixel_round_trip_in_scene_bounds():
    rng = np.random.default_rng(0)
    lo, hi = np.array(SCENE_BOUNDS[:3]), np.array(SCENE_BOUNDS[3:])
    xyz = torch.tensor(lo + rng.random((50, 3)) * (hi - lo), dtype=torch.float32)
    uv = world_to_pixel(xyz, SCENE_BOUNDS, 64)
    n = (xyz - torch.tensor(lo, dtype=torch.float32)) / torch.tensor(hi - lo, dtype=torch.float32)
    depths = {"top": 1 - n[:, 2], "front": 1 - n[:, 0], "side": n[:, 1]}
    for vi, view in enumerate(("top", "front", "side")):
        back = pixel_to_world(uv[:, vi], depths[view], view, SCENE_BOUNDS, 64)
        assert torch.allclose(back, xyz, atol=1e-5)


def test_nearest_point_wins():
    # two points on the same top-view ray: the higher one (nearer the top plane) must win in the top view;
    # on the same front ray (same y, z): the one with larger x wins
    pts = torch.tensor([[0.55, 0.55, 0.2], [0.55, 0.55, 0.8]])
    rgb = torch.tensor([[255, 0, 0], [0, 255, 0]], dtype=torch.uint8)
    out = render_views(pts, rgb, UNIT, size=8)
    assert torch.equal(out.rgb[0, 0, :, 3, 4], torch.tensor([0.0, 1.0, 0.0]))
    pts2 = torch.tensor([[0.2, 0.55, 0.55], [0.8, 0.55, 0.55]])
    out2 = render_views(pts2, rgb, UNIT, size=8)
    assert torch.equal(out2.rgb[0, 1, :, 3, 4], torch.tensor([0.0, 1.0, 0.0]))   # front looks along -x
    assert torch.equal(out2.rgb[0, 2, :, 3, 1], torch.tensor([1.0, 0.0, 0.0]))   # side: different pixels
    assert torch.equal(out2.rgb[0, 2, :, 3, 6], torch.tensor([0.0, 1.0, 0.0]))
    # the winner follows depth, not input order
    out3 = render_views(pts.flip(0), rgb, UNIT, size=8)  # now the red point is the high one
    assert torch.equal(out3.rgb[0, 0, :, 3, 4], torch.tensor([1.0, 0.0, 0.0]))


def test_inversion_on_points_and_black_background():
    rng = np.random.default_rng(1)
    pts = torch.tensor(rng.random((300, 3)), dtype=torch.float32)
    rgb = torch.tensor(rng.integers(0, 256, (300, 3)), dtype=torch.uint8)
    out = render_views(pts, rgb, UNIT, size=16)
    occ = out.occupancy.bool().expand_as(out.rgb)
    assert occ.any() and (~occ).any()
    assert torch.allclose(out.inverted_rgb[occ], 1.0 - out.rgb[occ], atol=1e-6)
    assert (out.inverted_rgb[~occ] == 0).all() and (out.rgb[~occ] == 0).all()
    # a black point becomes white in the inverted stream
    black = render_views(torch.tensor([[0.5, 0.5, 0.5]]), torch.zeros(1, 3, dtype=torch.uint8), UNIT, size=4)
    assert black.rgb.sum() == 0 and black.inverted_rgb[0, 0, :, 2, 2].tolist() == [1.0, 1.0, 1.0]
    assert render_views(pts, rgb, UNIT, size=16, invert=False).inverted_rgb is None


def test_points_outside_bounds_are_cropped():
    pts = torch.tensor([[1.5, 0.5, 0.5], [0.5, -0.1, 0.5], [0.5, 0.5, 2.0]])
    out = render_views(pts, torch.full((3, 3), 255, dtype=torch.uint8), UNIT, size=8)
    assert out.occupancy.sum() == 0 and out.rgb.sum() == 0 and out.depth.sum() == 0 and out.coords.sum() == 0


def test_batch_of_clouds_with_different_n_matches_single_renders():
    rng = np.random.default_rng(2)
    clouds = [rng.random((n, 3)).astype(np.float32) for n in (5, 200, 37)]
    colours = [rng.integers(0, 256, (len(c), 3)).astype(np.uint8) for c in clouds]
    pts, rgb, bi = pack_clouds(clouds, colours)
    batch = render_views(pts, rgb, UNIT, size=12, batch_index=bi)
    assert batch.rgb.shape == (3, 3, 3, 12, 12)
    for i, (c, col) in enumerate(zip(clouds, colours)):
        single = render_views(torch.tensor(c), torch.tensor(col), UNIT, size=12)
        for field in ("rgb", "inverted_rgb", "depth", "coords", "occupancy"):
            assert torch.equal(getattr(batch, field)[i], getattr(single, field)[0]), field
    # an empty cloud in the middle of a batch renders black
    pts, rgb, bi = pack_clouds([clouds[0], np.zeros((0, 3)), clouds[1]],
                               [colours[0], np.zeros((0, 3), np.uint8), colours[1]])
    out = render_views(pts, rgb, UNIT, size=12, batch_index=bi, batch_size=3)
    assert out.occupancy[1].sum() == 0 and out.occupancy[2].sum() > 0


def test_zoomed_cube_per_sample_bounds():
    # the same point rendered in a zoomed 0.2 m cube centred on it lands in the centre pixel
    p = torch.tensor([[0.1, 0.05, 0.3], [0.4, -0.2, 0.1]])
    bounds = zoom_bounds(p, 0.2)
    pts, rgb, bi = pack_clouds([p[:1], p[1:]], [np.full((1, 3), 9, np.uint8)] * 2)
    out = render_views(pts, rgb, bounds, size=16, batch_index=bi)
    for b in range(2):
        for v in range(3):
            assert out.occupancy[b, v, 0, 8, 8] == 1


def test_per_sample_cubes_match_single_renders_with_their_named_mask():
    # stage 2's cubes: the batch render (which drops the points outside each cube first) gives every cloud the
    # pixels, colours, depths and named mask of that cloud rendered alone in its cube
    rng = np.random.default_rng(5)
    clouds = [rng.random((n, 3)).astype(np.float32) for n in (300, 80, 500)]
    colours = [rng.integers(0, 256, (len(c), 3)).astype(np.uint8) for c in clouds]
    named = [rng.random(len(c)) < 0.3 for c in clouds]
    centres = torch.tensor([[0.5, 0.5, 0.5], [0.2, 0.7, 0.4], [0.8, 0.3, 0.6]])
    pts, rgb, bi = pack_clouds(clouds, colours)
    batch = render_views(pts, rgb, zoom_bounds(centres, 0.3), size=10, batch_index=bi,
                         named=torch.from_numpy(np.concatenate(named)))
    for i, (c, col, m) in enumerate(zip(clouds, colours, named)):
        single = render_views(torch.tensor(c), torch.tensor(col), zoom_bounds(centres[i], 0.3), size=10,
                              named=torch.from_numpy(m))
        for field in ("rgb", "inverted_rgb", "depth", "coords", "occupancy", "named"):
            assert torch.equal(getattr(batch, field)[i], getattr(single, field)[0]), field
        assert 0 < single.occupancy.sum() < single.occupancy.numel()


def test_back_project_and_gaussian_targets_recover_the_point():
    rng = np.random.default_rng(3)
    lo, hi = np.array(SCENE_BOUNDS[:3]), np.array(SCENE_BOUNDS[3:])
    xyz = torch.tensor(lo + (0.1 + 0.8 * rng.random((4, 3))) * (hi - lo), dtype=torch.float32)
    h = gaussian_heatmaps(xyz[:, None], SCENE_BOUNDS, 32, sigma=1.5)
    assert torch.allclose(h.sum(dim=(-1, -2)), torch.ones(4, 3))
    est = back_project(h, SCENE_BOUNDS)
    voxel = 0.9 / 32
    assert (est - xyz).abs().max() <= voxel  # within one voxel of the truth


def test_multi_peak_target_adds_and_renormalises():
    a, b = torch.tensor([0.2, 0.2, 0.2]), torch.tensor([0.8, 0.8, 0.8])
    h = gaussian_heatmaps(torch.stack([a, b])[None], UNIT, 20)
    ha = gaussian_heatmaps(a[None, None], UNIT, 20)
    hb = gaussian_heatmaps(b[None, None], UNIT, 20)
    assert torch.allclose(h, (ha + hb) / 2, atol=1e-6)
    masked = gaussian_heatmaps(torch.stack([a, b])[None], UNIT, 20, mask=torch.tensor([[True, False]]))
    assert torch.allclose(masked, ha, atol=1e-6)


def test_back_project_keeps_to_the_action_space():
    """A heatmap peaked below the table decodes to the lowest voxel the action space allows; with no voxel of
    the cube inside it, or ``allowed=None``, to the peak itself."""
    from tgm.core.bounds import ACTION_BOUNDS

    t = torch.tensor([[[0.1, 0.0, -0.015]]])
    b = torch.tensor([[0.025, -0.075, -0.017, 0.175, 0.075, 0.133]])
    h = gaussian_heatmaps(t, b, 24, 1.5)
    free, kept = back_project(h, b, allowed=None), back_project(h, b)
    assert free[0, 2] < ACTION_BOUNDS[2] <= kept[0, 2] < ACTION_BOUNDS[2] + 0.15 / 24
    assert torch.allclose(free[0, :2], kept[0, :2])
    below = torch.tensor([[0.025, -0.075, -0.5, 0.175, 0.075, -0.35]])
    hb = gaussian_heatmaps(torch.tensor([[[0.1, 0.0, -0.4]]]), below, 24, 1.5)
    assert torch.allclose(back_project(hb, below), back_project(hb, below, allowed=None))


def test_product_fusion_takes_the_voxel_every_view_agrees_on():
    """A top view sharply on one object (and less on another) against front and side views broadly on the other:
    the sum of probabilities follows the one sharp view, the product (sum of log-probabilities) the place every
    view gives mass to."""
    size = 16
    a, b = torch.tensor([0.2, 0.2, 0.5]), torch.tensor([0.8, 0.8, 0.5])
    sharp = [gaussian_heatmaps(p[None, None], UNIT, size, sigma=0.5)[:, :1] for p in (a, b)]
    top = 0.8 * sharp[0] + 0.2 * sharp[1]
    rest = gaussian_heatmaps(b[None, None], UNIT, size, sigma=3.0)[:, 1:]
    h = torch.cat([top, rest], 1) + 1e-9
    by_sum, by_product = back_project(h, UNIT, allowed=None), back_project(h.log(), UNIT, allowed=None)
    assert (by_sum[0, :2] - a[:2]).abs().max() < 1 / size
    assert (by_product[0] - b).abs().max() < 1 / size


def test_view_fusion_picks_the_scores_back_projection_sums():
    from tgm.config import ModelConfig, RenderConfig
    from tgm.model.policy import TGMPolicyNet

    logits = torch.randn(2, 3, 8, 8)
    for fusion, expected in (("sum", logits.flatten(2).softmax(-1)), ("product", logits.flatten(2).log_softmax(-1))):
        net = TGMPolicyNet(ModelConfig(render=RenderConfig(view_fusion=fusion), widths=[8], text_tokens=0))
        assert torch.allclose(net._view_scores(logits), expected.view_as(logits))
