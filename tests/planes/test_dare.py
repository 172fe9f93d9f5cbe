"""DaRe planes: initial decode equals the baseline's plane, zero highpass = smoothed lowpass, straight-through
masks follow their formula, wavelet-domain resampling preserves the plane, decoding is cached and invalidated, and
swapping the plane parameterisation to the dense grid gives exactly the baseline."""

import dataclasses

import pytest
import torch
import torch.nn.functional as F

from darenerf_plugin import registry
from darenerf_plugin.configs import serialize
from darenerf_plugin.data.scene import default_scene_info
from darenerf_plugin.engine.optim import build_optimizer
from darenerf_plugin.fields.base import FieldContext
from darenerf_plugin.planes.dare import DarePlaneConfig, DarePlanes
from darenerf_plugin.planes.dense import DensePlaneConfig
from darenerf_plugin.planes.masks import mask_loss, straight_through_mask, straight_through_mask_reference


def planes(seed=0, shapes=((3, 16, 12), (2, 8, 20)), dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(1, *s, generator=g, dtype=dtype) for s in shapes]


@pytest.mark.parametrize("levels", [1, 2])
@pytest.mark.parametrize("biort", ["near_sym_a", "near_sym_b", "antonini", "legall"])
def test_initial_decode_equals_the_initial_plane(levels, biort):
    init = planes(shapes=((3, 16, 12), (2, 8, 20)))
    dp = DarePlanes(DarePlaneConfig(levels=levels, biort=biort), init)
    for a, b in zip(dp.decode(), init):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


@pytest.mark.parametrize("levels", [1, 2, 3])
def test_the_coefficients_hold_four_values_per_texel_at_every_level(levels):
    """The 2-D DTCWT is 4:1 redundant at any depth: level 1 keeps a full-size lowpass and 6 complex subbands at
    half size (1 + 6 * 2 / 4 = 4 values per texel); each further level splits its lowpass into a half-size lowpass
    and subbands of the same 4:1 count. Deeper levels cost decode time, not parameters."""
    init = planes(shapes=((3, 32, 24), (2, 16, 40)))
    dp = DarePlanes(DarePlaneConfig(levels=levels), init)
    texels = sum(p.numel() for p in init)
    assert sum(p.numel() for p in dp.parameters()) == 4 * texels
    assert len(dp.highpass[0]) == levels


def test_zero_highpass_decodes_to_the_lowpass_smoothed_by_g0o():
    """J = 1: with every highpass coefficient zero, the inverse DTCWT is the separable 7-tap near_sym_a synthesis
    lowpass g0o applied to the lowpass map with symmetric (half-sample) extension."""
    dp = DarePlanes(DarePlaneConfig(), planes(shapes=((2, 10, 14),)))
    with torch.no_grad():
        for h in dp.highpass[0]:
            h.zero_()
    g0o = torch.tensor([-0.0107142857142857, -0.0535714285714286, 0.2607142857142857, 0.6071428571428571,
                        0.2607142857142857, -0.0535714285714286, -0.0107142857142857], dtype=torch.float64)
    lo = dp.lowpass[0].detach()
    idx_h = torch.tensor([2, 1, 0] + list(range(10)) + [9, 8, 7])
    idx_w = torch.tensor([2, 1, 0] + list(range(14)) + [13, 12, 11])
    x = lo[:, :, idx_h][:, :, :, idx_w]  # symmetric extension: edge samples repeated
    k = g0o.view(1, 1, 7, 1).repeat(2, 1, 1, 1)
    x = F.conv2d(x, k, groups=2)
    x = F.conv2d(x, k.transpose(2, 3), groups=2)
    torch.testing.assert_close(dp.decode()[0], x, atol=1e-12, rtol=0)
    # a constant lowpass decodes to the same constant (DC gain 1)
    with torch.no_grad():
        dp.lowpass[0].fill_(0.25)
    torch.testing.assert_close(dp.decode()[0], torch.full_like(x, 0.25), atol=1e-12, rtol=0)


def test_straight_through_mask_gradients_equal_their_formula():
    v = torch.tensor([0.5, -2.0, 3.0, 1.5], dtype=torch.float64, requires_grad=True)
    m = torch.tensor([1.0, -0.5, 0.0, -3.0], dtype=torch.float64, requires_grad=True)
    out = straight_through_mask(v, m)
    assert out.tolist() == [0.5, 0.0, 3.0, 0.0]  # hard mask 1[m >= 0]
    cot = torch.tensor([1.0, 2.0, -1.0, 0.5], dtype=torch.float64)
    gv, gm = torch.autograd.grad(out, (v, m), cot)
    s = torch.sigmoid(m.detach())
    torch.testing.assert_close(gv, cot * s)
    torch.testing.assert_close(gm, cot * v.detach() * s * (1 - s))
    torch.testing.assert_close(mask_loss([m]), m.sum())


@pytest.mark.parametrize("path", ["native", "torch"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_straight_through_mask_is_its_reference_to_the_bit(dtype, path, monkeypatch):
    """The one-pass mask gives MWN's expression's values and gradients bit for bit (signed zeros aside), on a
    subband-shaped tensor with kept, pruned and zero logits, with and without a gradient for the values: through
    the compiled CPU kernel and through its PyTorch path."""
    from darenerf_plugin.kernels import native
    from darenerf_plugin.planes import masks

    if path == "native" and not native.available():
        pytest.skip("compiled CPU kernel unavailable")
    if path == "torch":
        monkeypatch.setattr(masks, "_native", lambda *_: False)
    g = torch.Generator().manual_seed(3)
    shape = (1, 3, 6, 10, 12, 2)
    v0 = torch.randn(shape, generator=g, dtype=dtype) * 3
    m0 = torch.randn(shape, generator=g, dtype=dtype) * 2
    m0.view(-1)[::17] = 0.0
    cot = torch.randn(shape, generator=g, dtype=dtype)
    assert masks._native(v0, m0) == (path == "native")
    results = []
    for fn in (straight_through_mask, straight_through_mask_reference):
        v, m = v0.clone().requires_grad_(), m0.clone().requires_grad_()
        out = fn(v, m)
        results.append((out.detach(), *torch.autograd.grad(out, (v, m), cot)))
    for a, b in zip(*results):
        assert torch.equal(a, b)
    m = m0.clone().requires_grad_()
    (gm,) = torch.autograd.grad(straight_through_mask(v0, m), (m,), cot)  # values without a gradient
    assert torch.equal(gm, results[1][2])


def test_masked_planes_start_fully_kept_and_report_the_mask_loss():
    cfg = DarePlaneConfig(masks=True, mask_weight=1e-3)
    init = planes(dtype=torch.float32)
    dp = DarePlanes(cfg, init)
    assert dp.stats()["mask_kept_fraction"] == 1.0
    n = sum(m.numel() for m in dp.mask_logits())
    assert n == dp.num_coefficients()
    torch.testing.assert_close(dp.losses()["mask"], torch.tensor(1e-3 * n, dtype=torch.float32))
    for a, b in zip(dp.decode(), init):
        torch.testing.assert_close(a, b, atol=2e-6, rtol=0)


def test_wavelet_domain_resampling_preserves_the_decoded_plane():
    dp = DarePlanes(DarePlaneConfig(), planes())
    before = [p.detach() for p in dp.decode()]
    up = [F.interpolate(p, size=(2 * p.shape[-2], 2 * p.shape[-1]), mode="bilinear", align_corners=True)
          for p in before]
    dp.set_planes(up)
    for a, b in zip(dp.decode(), up):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


@pytest.mark.parametrize("levels", [1, 2])
def test_resampling_carries_the_mask_logits_over_the_same_window(levels):
    """Pruning survives an upsampling: the logits follow their plane (whole plane, or the cropped window of a box
    shrink) instead of being reset to "keep everything"."""
    dp = DarePlanes(DarePlaneConfig(levels=levels, masks=True), planes(dtype=torch.float32, shapes=((2, 16, 16),)))
    with torch.no_grad():
        for m in dp.mask_logits():  # prune the left half (width = dim -1 for lowpass, -2 for highpass)
            w = m.shape[-1] if m.dim() == 4 else m.shape[-2]
            (m[..., : w // 2] if m.dim() == 4 else m[..., : w // 2, :]).fill_(-1.0)  # symmetric to the +1 init
    kept_before = dp.stats()["mask_kept_fraction"]
    assert kept_before == pytest.approx(0.5)
    up = [F.interpolate(p.detach(), size=(32, 32), mode="bilinear", align_corners=True) for p in dp.decode()]
    dp.set_planes(up)
    assert dp.stats()["mask_kept_fraction"] == pytest.approx(0.5, abs=0.03)
    for m in dp.mask_logits():
        left = m[..., :2] if m.dim() == 4 else m[..., :2, :]
        right = m[..., -2:] if m.dim() == 4 else m[..., -2:, :]
        assert (left < 0).all() and (right > 0).all()
    # a crop to the right half of the plane (x in [0, 1]) keeps only unpruned logits
    dp.set_planes(up, windows=[((0.1, 1.0), (-1.0, 1.0))])
    assert dp.stats()["mask_kept_fraction"] == 1.0


def test_decoding_is_cached_without_grad_and_invalidated_by_updates():
    dp = DarePlanes(DarePlaneConfig(), planes(dtype=torch.float32))
    with torch.no_grad():
        a = dp.planes()
        b = dp.planes()
        assert a[0] is b[0]  # cached
        dp.lowpass[0].add_(1.0)  # an in-place update bumps the version counter
        c = dp.planes()
    assert c[0] is not a[0]
    torch.testing.assert_close(c[0] - a[0], torch.ones_like(a[0]), atol=1e-5, rtol=0)


def _scene(kind: str):
    if kind == "video":  # a Plenoptic rig: forward-facing, no alpha
        return dataclasses.replace(default_scene_info("dynamic"), family="plenoptic", forward_facing=True,
                                   has_alpha=False, num_times=30)
    if kind == "llff":  # a static forward-facing capture
        return dataclasses.replace(default_scene_info("static"), family="llff", forward_facing=True, has_alpha=False)
    return default_scene_info(kind)


@pytest.mark.parametrize("kind,baseline", [("dynamic", "hexplane"), ("video", "hexplane"), ("static", "tensorf"),
                                           ("llff", "tensorf")])
@pytest.mark.parametrize("preset", ["quick", "paper"])
def test_darenerf_differs_from_its_baseline_only_in_the_planes(kind, baseline, preset):
    scene = _scene(kind)
    dare = registry.method("darenerf").make_config(preset, scene)
    base = registry.method(baseline).make_config(preset, scene)
    assert isinstance(dare.model.field.planes, DarePlaneConfig)
    # the quick video preset's TV acts on the coefficient maps at ten times the baseline's weights, the quick LLFF
    # preset's at the baseline's weights
    video_quick = kind == "video" and preset == "quick"
    llff_quick = kind == "llff" and preset == "quick"
    assert dare.model.field.planes.tv_on == ("coefficients" if video_quick or llff_quick else "planes")
    scale = 10.0 if video_quick else 1.0
    df, bf = dare.model.field, base.model.field
    assert (df.tv_spatial, df.tv_temporal) == (bf.tv_spatial * scale, bf.tv_temporal * scale)
    df.tv_spatial, df.tv_temporal = bf.tv_spatial, bf.tv_temporal
    dare.model.field.planes = DensePlaneConfig()
    dare.method_name = base.method_name
    # the quick presets train the wavelet subbands at a quarter of the grid rate; the paper's one rate otherwise
    assert dare.optim.highpass_lr_scale == (0.25 if preset == "quick" else 1.0)
    assert base.optim.highpass_lr_scale == 1.0
    dare_optim = dataclasses.replace(dare.optim)
    dare.optim.highpass_lr_scale = base.optim.highpass_lr_scale
    assert serialize.to_dict(dare) == serialize.to_dict(base)
    # and the built fields have exactly the baseline's parameters (same seed -> same tensors)
    ctx = FieldContext(dynamic=kind in ("dynamic", "video"), num_times=8, grid_reso=(12, 14, 10), time_reso=6)
    torch.manual_seed(3)
    fa = dare.model.field.setup(context=ctx)
    torch.manual_seed(3)
    fb = base.model.field.setup(context=ctx)
    sa, sb = fa.state_dict(), fb.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    # ... and the same optimiser groups and rates: dense planes have no subbands for the highpass scale to act on
    ga = build_optimizer(dare_optim, fa.param_groups()).param_groups
    gb = build_optimizer(base.optim, fb.param_groups()).param_groups
    assert [(g["name"], g["lr"], [p.shape for p in g["params"]]) for g in ga] == \
        [(g["name"], g["lr"], [p.shape for p in g["params"]]) for g in gb]


def test_dare_field_starts_equal_to_the_dense_field():
    """Same seed: the DaRe field's decoded planes equal HexPlane's initial planes, so both start identical."""
    scene = default_scene_info("dynamic")
    dare = registry.method("darenerf").make_config("quick", scene).model.field
    dense = dataclasses.replace(dare, planes=DensePlaneConfig())
    ctx = FieldContext(dynamic=True, num_times=8, grid_reso=(12, 16, 10), time_reso=6)
    torch.manual_seed(5)
    fa = dare.setup(context=ctx)
    torch.manual_seed(5)
    fb = dense.setup(context=ctx)
    x = torch.rand(100, 3) * 2 - 1
    t = torch.rand(100, 1) * 2 - 1
    d = F.normalize(torch.randn(100, 3), dim=-1)
    with torch.no_grad():
        sa, sb = fa.prepare(), fb.prepare()
        torch.testing.assert_close(fa.density(sa, x, t), fb.density(sb, x, t), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(fa.color(sa, x, t, d), fb.color(sb, x, t, d), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("preset,family,weight", [("paper", "dnerf", 1e-11), ("paper", "plenoptic", 1e-11),
                                                   ("paper", "blender", 2.5e-11), ("quick", "dnerf", 7e-10),
                                                   ("quick", "plenoptic", 1.4e-9), ("quick", "blender", 1.4e-9),
                                                   ("quick", "llff", 3.8e-10)])
def test_darenerf_s_mask_weight_per_preset(preset, family, weight):
    """Supplementary E.1 / table S6 in the paper preset; in the quick preset lambda_m * lr_grid = 2.8e-11 (see
    QUICK_MASK_RATE): D-NeRF trains its planes at 0.04, the other families at 0.02; LLFF's product is 7.6e-12."""
    scene = dataclasses.replace(default_scene_info("static" if family in ("blender", "llff") else "dynamic"),
                                family=family, forward_facing=family in ("llff", "plenoptic"))
    cfg = registry.method("darenerf-s").make_config(preset, scene)
    planes = cfg.model.field.planes
    assert planes.masks and planes.mask_weight == weight  # exactly: config.json shows the value as written
    if preset == "quick":
        rate = 7.6e-12 if family == "llff" else 2.8e-11
        assert planes.mask_weight * cfg.optim.lr_grid == pytest.approx(rate, rel=1e-12)
    assert not registry.method("darenerf").make_config(preset, scene).model.field.planes.masks


def test_highpass_l1_is_the_weighted_sum_of_subband_magnitudes_and_leaves_the_lowpass_alone():
    from darenerf_plugin.wavelets import dtcwt_forward

    init = planes(dtype=torch.float64)
    dp = DarePlanes(DarePlaneConfig(levels=2, highpass_l1=1e-3), init)
    # golden value: the forward transform of the initial planes, computed independently of the module
    expected = sum(h.abs().sum() for p in init for h in dtcwt_forward(p, levels=2)[1])
    torch.testing.assert_close(dp.losses()["highpass_l1"], 1e-3 * expected)
    dp.losses()["highpass_l1"].backward()
    for lo in dp.lowpass_parameters():
        assert lo.grad is None  # the penalty never touches the lowpass
    for h in dp.highpass_parameters():
        # d/dh of w * |h| is w * sign(h): the same pull on every coefficient, at any grid size
        torch.testing.assert_close(h.grad, 1e-3 * torch.sign(h.detach()))
    assert "highpass_l1" not in DarePlanes(DarePlaneConfig(), init).losses()
    assert [n for n, _ in DarePlaneConfig(highpass_l1=-1.0).problems()] == ["highpass_l1"]
