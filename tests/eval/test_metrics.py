"""PSNR / SSIM / MS-SSIM / D-SSIM against hand-computed values, skimage and pytorch_msssim."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from darenerf_plugin.eval.metrics import (
    MS_SSIM_WEIGHTS,
    dssim,
    finite_or_none,
    ms_ssim,
    ms_ssim_levels,
    psnr,
    ssim,
)

skimage_metrics = pytest.importorskip("skimage.metrics")


def _sk_ssim(a: np.ndarray, b: np.ndarray) -> float:
    return float(
        skimage_metrics.structural_similarity(
            a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1
        )
    )


def _structured(h: int, w: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth image with edges and texture, and a blurred, shifted, quantised, noisy version of it."""
    rng = np.random.default_rng(seed)
    yy, xx = np.meshgrid(np.linspace(0, 1, h), np.linspace(0, 1, w), indexing="ij")
    r = 0.5 + 0.4 * np.sin(2 * np.pi * 3 * xx) * np.cos(2 * np.pi * 2 * yy)
    g = (xx + yy) / 2
    b = ((np.floor(xx * 8) + np.floor(yy * 8)) % 2) * 0.8 + 0.1  # checkerboard: sharp edges
    img = np.stack([r, g, b], -1)
    dist = 0.25 * img + 0.25 * np.roll(img, 1, 0) + 0.25 * np.roll(img, 1, 1) + 0.25 * np.roll(img, (1, 1), (0, 1))
    dist = np.round(dist * 31) / 31 + 0.02 * rng.standard_normal(img.shape)
    return img, np.clip(dist, 0, 1)


def _random(h: int, w: int, seed: int, noise: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.random((h, w, 3))
    return a, np.clip(a + noise * rng.standard_normal(a.shape), 0, 1)


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a))


# ---------------------------------------------------------------------------------------------------- PSNR
@pytest.mark.parametrize(
    ("err", "expected"),
    [(0.1, 20.0), (1.0, 0.0), (0.01, 40.0), (0.5, -10 * math.log10(0.25)), (0.001, 60.0)],
)
def test_psnr_golden_constant_error(err, expected):
    gt = torch.full((8, 6, 3), 0.0, dtype=torch.float64)
    pred = gt + err  # MSE = err^2
    assert psnr(pred, gt).item() == pytest.approx(expected, abs=1e-9)


def test_psnr_golden_mixed_and_batch():
    gt = torch.zeros(2, 4, 4, 3, dtype=torch.float64)
    pred = gt.clone()
    pred[0, :2] = 0.2  # half the pixels off by 0.2 -> MSE 0.02 -> 16.9897 dB
    pred[1] = 0.1  # MSE 0.01 -> 20 dB
    out = psnr(pred, gt)
    assert out.shape == (2,) and out.dtype == torch.float64
    assert out[0].item() == pytest.approx(-10 * math.log10(0.02), abs=1e-9)
    assert out[1].item() == pytest.approx(20.0, abs=1e-9)
    # per-image values, not the PSNR of the pooled MSE
    assert psnr(pred[1], gt[1]).item() == pytest.approx(out[1].item())


def test_psnr_data_range_and_float32():
    gt = torch.zeros(5, 5, 3)
    assert psnr(gt + 25.5, gt, data_range=255.0).item() == pytest.approx(20.0, abs=1e-6)
    assert psnr(torch.full((5, 5, 3), 0.1), gt).item() == pytest.approx(20.0, abs=1e-5)


def test_psnr_identical_is_inf_and_json_safe():
    img = torch.rand(2, 7, 9, 3)
    out = psnr(img, img.clone())
    assert torch.isinf(out).all() and (out > 0).all()
    assert finite_or_none(out[0]) is None
    assert finite_or_none(float("nan")) is None
    assert finite_or_none(None) is None
    assert finite_or_none(torch.tensor(20.5)) == 20.5
    json.dumps({"psnr": finite_or_none(out[0])}, allow_nan=False)  # strict JSON stays valid


def test_psnr_nan_propagates():
    gt = torch.zeros(4, 4, 3)
    pred = gt.clone()
    pred[0, 0, 0] = float("nan")
    assert torch.isnan(psnr(pred, gt))


def test_shape_checks():
    with pytest.raises(ValueError):
        psnr(torch.zeros(4, 4, 3), torch.zeros(4, 5, 3))
    with pytest.raises(ValueError):
        ssim(torch.zeros(4, 4), torch.zeros(4, 4))
    with pytest.raises(ValueError, match="at least 11"):
        ssim(torch.zeros(10, 30, 3), torch.zeros(10, 30, 3))
    with pytest.raises(ValueError, match="at least 11"):
        ms_ssim(torch.zeros(30, 10, 3), torch.zeros(30, 10, 3))
    with pytest.raises(TypeError):
        psnr(torch.zeros(4, 4, 3, dtype=torch.uint8), torch.zeros(4, 4, 3, dtype=torch.uint8))


# ---------------------------------------------------------------------------------------------------- SSIM
SIZES = [(11, 11), (16, 16), (11, 23), (33, 17), (75, 100), (100, 100), (96, 128)]


@pytest.mark.parametrize(("h", "w"), SIZES)
@pytest.mark.parametrize("kind", ["random", "structured"])
def test_ssim_matches_skimage(h, w, kind):
    a, b = (_random if kind == "random" else _structured)(h, w, seed=h * 1000 + w)
    ours = ssim(_t(b), _t(a)).item()
    assert abs(ours - _sk_ssim(b, a)) <= 1e-6
    # identical images: exactly 1 (up to rounding)
    assert ssim(_t(a), _t(a)).item() == pytest.approx(1.0, abs=1e-12)


def test_ssim_float32_input_and_batch():
    a, b = _structured(75, 100, seed=3)
    ref = _sk_ssim(b, a)
    # float32 inputs are promoted to float64 internally; only the input rounding (~1e-8) differs
    assert abs(ssim(_t(b).float(), _t(a).float()).item() - ref) <= 1e-6
    c, d = _random(75, 100, seed=4)
    batch = ssim(torch.stack([_t(b), _t(d)]), torch.stack([_t(a), _t(c)]))
    assert batch.shape == (2,)
    assert abs(batch[0].item() - ref) <= 1e-6
    assert abs(batch[1].item() - _sk_ssim(d, c)) <= 1e-6


def test_ssim_constant_images():
    # zero variance everywhere: only the luminance term and the constants remain
    a = np.full((20, 20, 3), 0.3)
    b = np.full((20, 20, 3), 0.6)
    assert abs(ssim(_t(b), _t(a)).item() - _sk_ssim(b, a)) <= 1e-6


@settings(max_examples=15, deadline=None)
@given(
    h=st.integers(11, 40),
    w=st.integers(11, 40),
    seed=st.integers(0, 2**16),
    noise=st.floats(0.0, 0.5),
)
def test_ssim_matches_skimage_property(h, w, seed, noise):
    a, b = _random(h, w, seed, noise)
    assert abs(ssim(_t(b), _t(a)).item() - _sk_ssim(b, a)) <= 1e-6


def test_ssim_is_differentiable():
    a = torch.rand(20, 20, 3, dtype=torch.float64, requires_grad=True)
    ssim(a, torch.rand(20, 20, 3, dtype=torch.float64)).backward()
    assert a.grad is not None and torch.isfinite(a.grad).all()


# ---------------------------------------------------------------------------------------------------- MS-SSIM
@pytest.mark.parametrize(("h", "w"), [(161, 161), (161, 200), (176, 203)])
@pytest.mark.parametrize("kind", ["random", "structured"])
def test_ms_ssim_matches_pytorch_msssim(h, w, kind):
    pm = pytest.importorskip("pytorch_msssim")
    a, b = (_random if kind == "random" else _structured)(h, w, seed=h + w)
    x, y = _t(b), _t(a)
    assert ms_ssim_levels(h, w) == 5
    ours = ms_ssim(x, y).item()
    nchw = lambda t: t.permute(2, 0, 1)[None]  # noqa: E731
    ref32 = pm.ms_ssim(nchw(x).float(), nchw(y).float(), data_range=1, size_average=True).item()
    ref64 = pm.ms_ssim(nchw(x), nchw(y), data_range=1, size_average=True).item()
    assert abs(ours - ref32) <= 1e-5
    assert abs(ours - ref64) <= 1e-6  # pytorch_msssim builds its window in float32 -> ~1e-7 left
    # batch of two = pytorch_msssim per image (size_average=False)
    batch = ms_ssim(torch.stack([x, y]), torch.stack([y, y]))
    assert batch.shape == (2,)
    assert abs(batch[0].item() - ours) <= 1e-12
    assert batch[1].item() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize(
    ("h", "w", "levels"),
    [(10, 500, 0), (11, 11, 1), (20, 20, 1), (21, 21, 2), (75, 100, 3), (100, 100, 4), (96, 128, 4),
     (128, 96, 4), (160, 1000, 4), (161, 161, 5), (1024, 768, 5)],
)
def test_ms_ssim_levels_rule(h, w, levels):
    assert ms_ssim_levels(h, w) == levels


@pytest.mark.parametrize(("h", "w"), [(100, 100), (96, 128), (75, 100), (16, 16)])
def test_ms_ssim_small_images(h, w):
    a, _ = _structured(h, w, seed=7)
    x = _t(a)
    assert ms_ssim(x, x.clone()).item() == pytest.approx(1.0, abs=1e-12)
    assert dssim(x, x.clone()).item() == pytest.approx(0.0, abs=1e-12)
    rng = np.random.default_rng(1)
    noise = rng.standard_normal(a.shape)
    vals = [ms_ssim(_t(np.clip(a + s * noise, 0, 1)), x).item() for s in (0.01, 0.03, 0.1, 0.3)]
    assert all(0.0 <= v < 1.0 for v in vals)
    assert all(v1 > v2 for v1, v2 in zip(vals, vals[1:])), vals
    d = [dssim(_t(np.clip(a + s * noise, 0, 1)), x).item() for s in (0.01, 0.3)]
    assert d[0] == pytest.approx((1 - vals[0]) / 2) and d[1] == pytest.approx((1 - vals[-1]) / 2)


def test_ms_ssim_small_rule_is_renormalised_truncation():
    """The M-scale value equals the hand-built product with w[:M] / sum(w[:M]) (checked on 100x100, M = 4)."""
    a, b = _structured(100, 100, seed=11)
    x, y = _t(b), _t(a)
    # build the 4 scales by hand with pytorch's avg-pool (all even sides here: 100 -> 50 -> 25 -> 13 (padded))
    import torch.nn.functional as F

    from darenerf_plugin.eval.metrics import _gaussian_window, _ssim_and_cs

    win = _gaussian_window(torch.float64, torch.device("cpu"))
    xs, ys = x.permute(2, 0, 1)[None], y.permute(2, 0, 1)[None]
    terms = []
    for level in range(4):
        s, cs = _ssim_and_cs(xs, ys, win, 1.0)
        terms.append(cs if level < 3 else s)
        pad = [d % 2 for d in xs.shape[2:]]
        xs, ys = F.avg_pool2d(xs, 2, padding=pad), F.avg_pool2d(ys, 2, padding=pad)
    w = torch.tensor(MS_SSIM_WEIGHTS[:4], dtype=torch.float64)
    w = w / w.sum()
    expected = torch.prod(torch.stack(terms).clamp_min(0) ** w.view(-1, 1, 1), 0).mean().item()
    assert ms_ssim(x, y).item() == pytest.approx(expected, abs=1e-12)
