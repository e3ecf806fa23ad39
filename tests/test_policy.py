import numpy as np
import pytest
import torch

from tgm.config import ModelConfig
from tgm.core.action import ACTION_DIM
from tgm.model.batch import collate, make_sample
from tgm.model.color_inversion import color_streams
from tgm.model.policy import TGMPolicyNet
from tgm.model.render import render_views

torch.set_num_threads(1)
# instruction features as the policy takes them: the pooled row, then token rows (all padding here)
EMB = np.zeros((1 + ModelConfig().text_tokens, 384), np.float32)


def _scene(rng, target, n_table=3000, n_cube=400):
    """A grey table with a red cube at the target and a blue distractor cube."""
    table = np.c_[rng.uniform(-0.3, 0.5, n_table), rng.uniform(-0.4, 0.4, n_table), np.zeros(n_table)]

    def cube(x, y, h=0.04):
        return np.array([x, y, h / 2]) + rng.uniform(-h / 2, h / 2, (n_cube, 3))

    pts = np.concatenate([table, cube(target[0], target[1]), cube(-0.1, 0.2)]).astype(np.float32)
    rgb = np.concatenate([np.full((n_table, 3), 90), np.tile([200, 30, 30], (n_cube, 1)),
                          np.tile([30, 30, 200], (n_cube, 1))]).astype(np.uint8)
    return pts, rgb


def _tiny(**kw):
    return ModelConfig(widths=[8, 16, 32], render={"image_size": 16, "stage2_image_size": 16}, **kw)


@pytest.mark.parametrize("stream", ["invert", "depth", "none"])
def test_color_streams_and_loss_for_every_variant(stream):
    rng = np.random.default_rng(0)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 300, 50)
    views = render_views(torch.tensor(pts), torch.tensor(rgb), size=16)
    streams = color_streams(views, stream)
    assert len(streams) == (1 if stream == "none" else 2) and streams[0].shape == (3, 8, 16, 16)
    if stream == "invert":
        occ = views.occupancy[0].bool().expand(-1, 3, -1, -1)
        assert torch.allclose(streams[1][:, :3][occ], 1 - streams[0][:, :3][occ])
    net = TGMPolicyNet(_tiny(color_stream=stream, coarse_to_fine=(stream != "none")))
    s = make_sample(pts, rgb, "x", [0.1, 0.0, 0.04, 0, 0, 0, 1, 0], embedding=EMB)
    loss, metrics = net.loss(collate([s, s]))
    assert loss.ndim == 0 and torch.isfinite(loss) and "loss_rotation" in metrics
    loss.backward()
    a = net.predict(pts, rgb, EMB)
    assert a.shape == (ACTION_DIM,) and a.dtype == np.float32


def test_multi_peak_targets_in_the_loss():
    rng = np.random.default_rng(1)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 300, 50)
    s = make_sample(pts, rgb, "x", [0.1, 0.0, 0.04, 0, 0, 0, 1, 0], embedding=EMB,
                    extra_targets=np.array([[-0.1, 0.2, 0.04]], np.float32))
    batch = collate([s, make_sample(pts, rgb, "x", [0.1, 0.0, 0.04, 0, 0, 0, 1, 0],
                                    embedding=EMB)])
    assert batch["target_points"].shape == (2, 2, 3) and batch["target_mask"].tolist() == [[True, True],
                                                                                           [True, False]]
    loss, _ = TGMPolicyNet(_tiny()).loss(batch)
    assert torch.isfinite(loss)


def test_net_fits_one_synthetic_sample():
    """The default network learns one scene: loss falls and the predicted position ends within 2 cm (its wall
    time: benchmarks/policy_fit.py)."""
    rng = np.random.default_rng(0)
    target = np.array([0.15, -0.1, 0.04], np.float32)
    pts, rgb = _scene(rng, target)
    emb = rng.normal(size=(1 + 4, 384)).astype(np.float32)
    s = make_sample(pts, rgb, "pick the red cube", [*target, 0.0, 0.0, 0.5, 0.0, 0.0], embedding=emb)
    torch.manual_seed(0)
    net = TGMPolicyNet(ModelConfig())
    opt = torch.optim.AdamW(net.parameters(), 2e-3)
    batch = collate([s])
    losses = []
    for _ in range(40):
        loss, metrics = net.loss(batch, torch.Generator().manual_seed(len(losses)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    a = net.predict(pts, rgb, emb)
    assert np.mean(losses[-5:]) < 0.6 * losses[0], losses
    assert np.linalg.norm(a[:3] - target) < 0.02, a
    assert a[6] == 0.0 and a[7] == 0.0                       # gripper closed, collisions respected
    assert abs(a[5] - 0.5) <= np.deg2rad(2.5) + 1e-6         # yaw within its 5-degree bin


def test_rotation_loss_sums_axes_and_smooths_circularly():
    from tgm.model.policy import rotation_cross_entropy

    logits = torch.zeros(2, 3, 72)
    bins = torch.tensor([[0, 10, 71], [5, 5, 5]])
    # uniform logits: log(72) per axis, summed over the three axes
    assert torch.isclose(rotation_cross_entropy(logits, bins), torch.tensor(3 * np.log(72.0), dtype=torch.float32), atol=1e-5)
    # one-hot: a confident hit costs ~0, a confident miss by one bin as much as a miss by 30
    hit = torch.full((1, 3, 72), -20.0)
    hit[0, torch.arange(3), bins[0]] = 20.0
    assert rotation_cross_entropy(hit, bins[:1]) < 1e-3
    near = torch.roll(hit, 1, dims=-1)
    far = torch.roll(hit, 30, dims=-1)
    assert torch.isclose(rotation_cross_entropy(near, bins[:1]), rotation_cross_entropy(far, bins[:1]))
    # smoothed: a prediction shaped like the target but one bin off costs much less than one 30 bins off, and
    # bin 71 sits next to bin 0 (wrap-around)
    def peaked(centres):
        d = (torch.arange(72).view(1, 1, 72) - torch.tensor(centres).view(1, 3, 1)).abs()
        d = torch.minimum(d, 72 - d).float()
        return -0.5 * (d / 1.5) ** 2 * 4

    best = rotation_cross_entropy(peaked([0, 10, 71]), bins[:1], 1.5)
    one_off = rotation_cross_entropy(peaked([1, 11, 0]), bins[:1], 1.5)
    far_off = rotation_cross_entropy(peaked([30, 40, 41]), bins[:1], 1.5)
    assert best < one_off < 0.2 * far_off
    wrapped = rotation_cross_entropy(peaked([71, 9, 70]), bins[:1], 1.5)   # one bin off the other way, via the wrap
    assert torch.isclose(wrapped, one_off, rtol=1e-4)


def test_text_dim_must_be_the_text_encoders_feature_size():
    from tgm.config import ConfigError
    from tgm.train.loop import check_text_dim

    assert check_text_dim(ModelConfig(), 384) == 384
    with pytest.raises(ConfigError, match=r"model.text_dim is 384 but the clip text encoder gives 512.*text_dim=512"):
        check_text_dim(ModelConfig(text_encoder="clip"), 512)
    assert check_text_dim(ModelConfig(text_encoder="clip", text_dim=512), 512) == 512


def test_colour_grounding_marks_the_pixels_of_the_colour_its_words_name_and_learns_through_the_loss():
    from tgm.model.network import ColorGrounding

    rng = np.random.default_rng(0)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 3000, 400)
    views = render_views(torch.tensor(pts), torch.tensor(rgb), size=16)
    g = ColorGrounding(1, [1])
    with torch.no_grad():                    # whatever the words, the colour read is the red cube's
        g.color.weight.zero_()
        g.color.bias.copy_(torch.logit(torch.tensor([200, 30, 30]) / 255.0))
        g.proj[0].weight.fill_(1.0)
        g.proj[0].bias.zero_()
    match = g(views, g.colors(torch.randn(1, 5, 1), None), [torch.zeros(3, 1, 16, 16)])[0][:, 0]
    px = views.rgb[0].permute(0, 2, 3, 1)                                       # [V, S, S, 3]
    red = (px - torch.tensor([200, 30, 30]) / 255.0).abs().amax(-1) < 0.02
    blue = (px - torch.tensor([30, 30, 200]) / 255.0).abs().amax(-1) < 0.02
    empty = views.occupancy[0, :, 0] == 0
    assert red.any() and blue.any() and empty.any()
    assert match[red].min() > 0.99 and match[blue].max() < 0.01 and match[empty].abs().max() == 0
    # in the network, the loss reaches the words' queries and the colour they are read as
    net = TGMPolicyNet(_tiny(color_grounding=2))
    s = make_sample(pts, rgb, "x", [0.1, 0.0, 0.04, 0, 0, 0, 1, 0],
                    embedding=rng.normal(size=EMB.shape).astype(np.float32))
    loss, _ = net.loss(collate([s, s]))
    loss.backward()
    grounding = [m for m in net.modules() if isinstance(m, ColorGrounding)]
    assert grounding and all(m.query.grad.abs().sum() > 0 and m.color.weight.grad.abs().sum() > 0
                             for m in grounding)
    off = _tiny(color_grounding=0, color_grounding_loss=0, color_grounding_teacher=False)
    assert not any(isinstance(m, ColorGrounding) for m in TGMPolicyNet(off).modules())


def test_the_grounding_loss_teaches_the_first_colour_read_to_be_the_named_objects():
    """Trained on the semantic mask alone (the red cube named), the first colour read becomes the cube's red."""
    from tgm.model.network import ColorGrounding, grounding_loss

    rng = np.random.default_rng(0)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 300, 50)
    sem = np.r_[np.zeros(300, np.uint8), np.ones(50, np.uint8), np.zeros(50, np.uint8)]
    batch = collate([make_sample(pts, rgb, "x", np.zeros(8), embedding=EMB, semantic=sem),
                     make_sample(pts, rgb, "x", np.zeros(8), embedding=EMB)])
    assert batch["semantic"].tolist() == sem.tolist() + [0] * len(sem)
    torch.manual_seed(0)
    g = ColorGrounding(2, [8])
    tok = torch.randn(2, 3, 8)
    opt = torch.optim.Adam(g.parameters(), 0.05)
    first = None
    for _ in range(150):
        loss = grounding_loss(g, g.colors(tok, None), batch)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.2 * first, (first, loss.item())
    assert torch.allclose(g.colors(tok, None)[0, 0], torch.tensor([200, 30, 30]) / 255.0, atol=0.05)
    assert grounding_loss(g, g.colors(tok, None), {**batch, "semantic": torch.zeros_like(batch["semantic"])}) == 0
    with pytest.raises(ValueError, match="needs model.color_grounding"):
        _tiny(color_grounding=0)
    net = TGMPolicyNet(_tiny(color_grounding=1, color_grounding_loss=1.0))
    _, metrics = net.loss(batch)
    assert "loss_grounding" in metrics and "loss_grounding" not in TGMPolicyNet(
        _tiny(color_grounding=1, color_grounding_loss=0, color_grounding_teacher=False)).loss(batch)[1]


def test_the_grounding_loss_over_distinct_colours_is_the_per_point_loss():
    """The loss sums over (sample, colour, mask bit) with counts; it equals the balanced cross-entropy written
    out point by point, in value and in its gradients (other label bits ignored, a sample without a mask out)."""
    from tgm.core.types import MASK_NAMED, MASK_ROBOT
    from tgm.model.network import ColorGrounding, grounding_loss

    rng = np.random.default_rng(3)
    palette = rng.integers(0, 256, (12, 3)).astype(np.uint8)
    n = (400, 300, 250)
    bi = torch.from_numpy(np.repeat(np.arange(3), n))
    rgb = torch.from_numpy(palette[rng.integers(0, 12, sum(n))])
    sem = torch.from_numpy((rng.random(sum(n)) < 0.2) * MASK_NAMED + (rng.random(sum(n)) < 0.3) * MASK_ROBOT)
    sem = sem.to(torch.uint8)
    sem[bi == 1] &= ~MASK_NAMED & 0xFF                        # the second sample names nothing
    torch.manual_seed(0)
    g = ColorGrounding(2, [8])
    colors = torch.rand(3, 2, 3, requires_grad=True)
    loss = grounding_loss(g, colors, {"batch_index": bi, "rgb": rgb, "semantic": sem})
    grads = torch.autograd.grad(loss, [colors, g.log_sharpness])
    m = g.match(rgb.float() / 255.0, colors[bi, :1])[..., 0].clamp(1e-4, 1 - 1e-4)
    pos = (sem & MASK_NAMED) > 0
    ref = sum((-m[(bi == b) & pos].log()).mean() + (-(1 - m[(bi == b) & ~pos]).log()).mean() for b in (0, 2)) / 2
    assert torch.allclose(loss, ref, rtol=1e-5)
    for got, want in zip(grads, torch.autograd.grad(ref, [colors, g.log_sharpness])):
        assert torch.allclose(got, want, rtol=1e-4, atol=1e-6)


def test_dropping_the_robots_points_renders_and_predicts_as_the_scene_without_them():
    """model.robot_points = "drop": the points whose label bits mark the robot leave every view, in training and
    at inference; the named object's bit alone drops nothing; without label bits, or in training without any
    robot bit, the network refuses."""
    from tgm.core.types import MASK_NAMED, MASK_ROBOT

    rng = np.random.default_rng(0)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 300, 50)
    labels = np.r_[np.zeros(300, np.uint8), np.full(50, MASK_NAMED, np.uint8), np.full(50, MASK_ROBOT, np.uint8)]
    torch.manual_seed(0)
    drop = TGMPolicyNet(_tiny(robot_points="drop")).eval()
    keep = TGMPolicyNet(_tiny()).eval()
    keep.load_state_dict(drop.state_dict())
    action = [0.1, 0.0, 0.04, 0, 0, 0, 1, 0]
    full = collate([make_sample(pts, rgb, "x", action, embedding=EMB, semantic=labels)])
    scene = collate([make_sample(pts[:350], rgb[:350], "x", action, embedding=EMB, semantic=labels[:350])])
    bounds = torch.tensor([[-0.35, -0.45, -0.02, 0.55, 0.45, 0.88]])
    assert torch.equal(drop.render(full, bounds, 16).rgb, keep.render(scene, bounds, 16).rgb)
    assert not torch.equal(keep.render(full, bounds, 16).rgb, keep.render(scene, bounds, 16).rgb)
    torch.manual_seed(1)
    loss_drop = drop.loss(full, generator=torch.Generator().manual_seed(0))[0]
    loss_keep = keep.loss(scene, generator=torch.Generator().manual_seed(0))[0]
    assert torch.allclose(loss_drop, loss_keep)
    np.testing.assert_array_equal(drop.predict(pts, rgb, EMB, labels=labels),
                                  keep.predict(pts[:350], rgb[:350], EMB))
    with pytest.raises(ValueError, match="label bits"):
        drop.predict(pts, rgb, EMB)
    with pytest.raises(ValueError, match="predate"):     # a training batch from demos recorded before the bit
        drop.train().loss(scene, generator=torch.Generator().manual_seed(0))


def test_the_oracle_grounding_map_is_the_named_objects_mask():
    """model.color_grounding_oracle: the first grounding map is the rendered mask of the points labelled
    MASK_NAMED (zeros without labels), so what the network predicts follows the label, not the colour read."""
    from tgm.core.types import MASK_NAMED
    from tgm.model.network import ColorGrounding

    rng = np.random.default_rng(0)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 3000, 400)
    sem = np.r_[np.zeros(3000, np.uint8), np.zeros(400, np.uint8), np.full(400, MASK_NAMED, np.uint8)]  # blue named
    views = render_views(torch.tensor(pts), torch.tensor(rgb), size=16, named=torch.tensor(sem > 0))
    px = views.rgb[0].permute(0, 2, 3, 1)
    blue = (px - torch.tensor([30, 30, 200]) / 255.0).abs().amax(-1) < 0.02
    assert blue.any() and torch.equal(views.named[0, :, 0] > 0, blue)
    g = ColorGrounding(1, [1])
    with torch.no_grad():
        g.proj[0].weight.fill_(1.0)
        g.proj[0].bias.zero_()
    out = g(views, g.colors(torch.randn(1, 5, 1), None), [torch.zeros(3, 1, 16, 16)])[0][:, 0]
    assert torch.equal(out > 0.5, blue)
    with pytest.raises(ValueError, match="needs model.color_grounding"):
        _tiny(color_grounding=0, color_grounding_loss=0, color_grounding_teacher=False, color_grounding_oracle=True)
    net = TGMPolicyNet(_tiny(color_grounding=1, color_grounding_oracle=True, color_grounding_loss=0,
                             color_grounding_teacher=False)).eval()
    heat = {}
    for name, labels in (("blue", sem), ("red", np.r_[np.zeros(3000), np.ones(400), np.zeros(400)].astype(np.uint8)),
                         ("none", None)):
        batch = collate([make_sample(pts, rgb, "x", np.zeros(8), embedding=EMB, semantic=labels)])
        with torch.no_grad():
            heat[name] = net._stage(net.stage1, batch, net.scene_bounds[None])[0]["heatmap_logits"]
    assert not torch.allclose(heat["blue"], heat["red"]) and not torch.allclose(heat["none"], heat["blue"])
    assert net.loss(collate([make_sample(pts, rgb, "x", np.zeros(8), embedding=EMB, semantic=sem)] * 2))[0].isfinite()


def test_the_teacher_forced_grounding_map_is_the_mask_in_training_and_the_thresholded_read_at_inference():
    """model.color_grounding_teacher: where a training sample has a named mask the first map is that mask; where
    it has none (-1), and always at inference, it is the first colour read's match thresholded at 0.5."""
    from tgm.core.types import MASK_NAMED
    from tgm.model.network import ColorGrounding

    rng = np.random.default_rng(0)
    pts, rgb = _scene(rng, (0.1, 0.0, 0.04), 3000, 400)
    sem = np.r_[np.zeros(3400, np.uint8), np.full(400, MASK_NAMED, np.uint8)]          # the blue cube named
    views = render_views(torch.tensor(pts), torch.tensor(rgb), size=16, named=torch.tensor(sem > 0))
    px = views.rgb[0].permute(0, 2, 3, 1)
    red = (px - torch.tensor([200, 30, 30]) / 255.0).abs().amax(-1) < 0.02
    blue = views.named[0, :, 0] > 0
    g = ColorGrounding(1, [1], teacher=True)
    with torch.no_grad():                    # the colour read is the red cube's: the map disagrees with the mask
        g.color.weight.zero_()
        g.color.bias.copy_(torch.logit(torch.tensor([200, 30, 30]) / 255.0))
        g.proj[0].weight.fill_(1.0)
        g.proj[0].bias.zero_()
    colors = g.colors(torch.randn(1, 5, 1), None)

    def first_map(v):
        return g(v, colors, [torch.zeros(3, 1, 16, 16)])[0][:, 0]
    assert torch.equal(first_map(views), blue.float())
    for unlabelled in (views._replace(named=torch.full_like(views.named, -1.0)), views._replace(named=None)):
        assert torch.equal(first_map(unlabelled), red.float())
    with pytest.raises(ValueError, match="needs model.color_grounding_loss"):
        _tiny(color_grounding=1, color_grounding_loss=0)
    net = TGMPolicyNet(_tiny(color_grounding=1, color_grounding_loss=1.0, color_grounding_teacher=True))
    labelled = collate([make_sample(pts, rgb, "x", np.zeros(8), embedding=EMB, semantic=sem)])
    assert net.loss(labelled)[0].isfinite()
    net.eval()                               # inference reads no labels
    bare = collate([make_sample(pts, rgb, "x", np.zeros(8), embedding=EMB)])
    assert torch.equal(net.predict_batch(labelled), net.predict_batch(bare))
