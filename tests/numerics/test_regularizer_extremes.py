"""Regularisers (kernels/regularizers.py) on degenerate plane shapes and extreme values."""

from __future__ import annotations

import math

import pytest
import torch

from darenerf_plugin.kernels.regularizers import positional_encoding, total_variation


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_total_variation_golden_on_the_smallest_planes(dtype):
    """TV of 2x2, 2x1, 1x2, 1x1 and constant planes equals its hand-computed value.

    2 x 2 plane [[0, 1], [2, 3]]: dH = 2, dW = 1, so TV = 2 (8/2 + w * 2/2) = 10 (w = 1) or 12 (w = 2); a 2 x 1
    line has only the height term, 1 x 2 only the width term, a 1 x 1 plane and a constant plane have TV exactly
    0 (no 0/0).
    """
    p = torch.tensor([[0.0, 1.0], [2.0, 3.0]], dtype=dtype).view(1, 1, 2, 2)
    assert float(total_variation(p)) == 10.0 and float(total_variation(p, width_weight=2.0)) == 12.0
    assert float(total_variation(p[..., :1])) == 8.0  # 2 x 1: 2 * (2^2 / 1)
    assert float(total_variation(p[..., :1, :])) == 2.0  # 1 x 2: 2 * (1^2 / 1)
    assert float(total_variation(p[..., :1, :1])) == 0.0
    assert float(total_variation(torch.full((1, 3, 512, 512), 7.5, dtype=dtype))) == 0.0


@pytest.mark.parametrize("scale", [1e-10, 1.0, 1e15], ids=["1e-10", "1", "1e15"])
def test_total_variation_at_extreme_magnitudes_is_relative_accurate(scale):
    """TV of float32 planes at magnitude 1e-10 .. 1e15 is relative-accurate, gradients finite.

    float32 planes of magnitude 1e-10 .. 1e15 (squares 1e-20 .. 1e30): TV = scale^2 TV(unit plane) to 1e-5
    relative, and its gradient is finite and scale times the unit one.
    """
    g = torch.Generator().manual_seed(0)
    base = torch.randn(1, 2, 33, 17, generator=g, dtype=torch.float64)
    ref = total_variation(base, 2.0)
    p = (base * scale).float().requires_grad_()
    tv = total_variation(p, 2.0)
    assert math.isfinite(float(tv.detach()))
    assert abs(float(tv.detach()) / scale**2 / float(ref) - 1) <= 1e-5
    (gp,) = torch.autograd.grad(tv, p)
    bg = base.clone().requires_grad_()
    (gref,) = torch.autograd.grad(total_variation(bg, 2.0), bg)
    assert bool(torch.isfinite(gp).all())
    torch.testing.assert_close(gp.double() / scale, gref, rtol=0, atol=1e-5 * float(gref.abs().max()))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_positional_encoding_at_zero_huge_inputs_and_no_frequencies(dtype):
    """Positional encoding of 0, +-1e4 and with no frequencies: exact, bounded, finite gradients.

    n_freqs = 0 gives a (P, 0) encoding; x = 0 encodes to exactly [0 ..., 1 ...]; x = +-1e4 (2^9 x = 5e6) stays
    in [-1, 1] with finite gradients.
    """
    x = torch.tensor([[0.0, -0.0, 1e4], [-1e4, 1e-30, 3.0]], dtype=dtype, requires_grad=True)
    assert positional_encoding(x, 0).shape == (2, 0)
    e = positional_encoding(x, 10)
    assert e.shape == (2, 60)
    assert e[0, :20].tolist() == [0.0] * 20 and e[0, 30:50].tolist() == [1.0] * 20
    assert bool(torch.isfinite(e).all()) and float(e.detach().abs().max()) <= 1.0
    (g,) = torch.autograd.grad(e.sum(), x)
    assert bool(torch.isfinite(g).all()) and float(g.abs().max()) <= 2 * sum(2.0**k for k in range(10))
