"""Volume rendering (kernels/volume.py) at extreme densities and ray lengths, and its invariants as properties.

Reference: float64 quadrature with an exclusive cumulative sum, T_i = exp(-sum_{j<i} tau_j), w_i = T_i (1 - e^-tau_i).
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from darenerf_plugin.kernels.sampling import stratified_samples
from darenerf_plugin.kernels.volume import composite, render_weights

DTYPES = pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])


def reference_weights(sigma: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """float64 weights; the exclusive sum is built from the preceding samples only (never a difference)."""
    tau = sigma.double() * deltas.double()
    excl = torch.cat([torch.zeros_like(tau[..., :1]), tau.cumsum(-1)[..., :-1]], dim=-1)
    return torch.exp(-excl) * -torch.expm1(-tau)


def finite(*ts: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in ts)


@DTYPES
@pytest.mark.parametrize("big", [1e3, 1e6])
def test_opaque_first_sample_takes_all_weight(dtype, big):
    """A density of 1e3 / 1e6 at the first sample makes it opaque: weight exactly 1 there, 0 behind, no background."""
    sigma = torch.tensor([[big, big, 5.0, 0.0]], dtype=dtype, requires_grad=True)
    deltas = torch.full((1, 4), 0.1, dtype=dtype)  # tau = 100 or 1e5: e^-tau is below every dtype's epsilon
    rgb = torch.tensor([[[0.2, 0.4, 0.6], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]], dtype=dtype,
                       requires_grad=True)
    z = torch.tensor([[1.0, 2.0, 3.0, 4.0]], dtype=dtype)
    w, alpha = render_weights(sigma, deltas)
    assert float(w[0, 0]) == 1.0 and float(alpha[0, 0]) == 1.0
    assert float(w[0, 1:].max()) <= 1e-40  # e^-100 (a denormal in float32) behind it
    color, acc, depth = composite(w, rgb, z, torch.ones(1, 3, dtype=dtype))
    torch.testing.assert_close(color, rgb[:, 0].detach(), rtol=0, atol=1e-40)
    assert float(acc) == 1.0 and abs(float(depth) - 1.0) <= 1e-40
    g_sigma, g_rgb = torch.autograd.grad(color.sum() + depth.sum(), [sigma, rgb])
    assert finite(g_sigma, g_rgb)
    # the colour gradient goes to the opaque sample only, and the saturated density has a zero gradient
    assert g_rgb[0, 0].tolist() == [1.0, 1.0, 1.0] and float(g_rgb[0, 1:].abs().max()) <= 1e-40
    assert abs(float(g_sigma[0, 0])) <= 1e-40


@DTYPES
def test_zero_density_gives_zero_weight_and_full_background(dtype):
    """Zero density: zero weights, exactly the background, and the known first-order gradient.

    sigma = 0 everywhere: weights exactly 0, colour exactly the background, depth 0; the density gradient is
    the known first-order term d colour / d sigma_i = delta_i (rgb_i - background).
    """
    s = 5
    sigma = torch.zeros(2, s, dtype=dtype, requires_grad=True)
    deltas = torch.linspace(0.01, 0.05, s, dtype=dtype).expand(2, s)
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(2, s, 3, generator=g, dtype=dtype)
    bg = torch.tensor([[1.0, 1.0, 1.0], [0.25, 0.5, 0.75]], dtype=dtype)
    w, alpha = render_weights(sigma, deltas)
    assert float(w.abs().max()) == 0.0 and float(alpha.abs().max()) == 0.0
    color, acc, depth = composite(w, rgb, torch.arange(s, dtype=dtype).expand(2, s), bg)
    assert torch.equal(color, bg) and float(acc.abs().max()) == 0.0 and float(depth.abs().max()) == 0.0
    (g_sigma,) = torch.autograd.grad(color.sum(), sigma)
    expected = deltas * (rgb - bg[:, None, :]).sum(-1)
    torch.testing.assert_close(g_sigma, expected, rtol=1e-6, atol=1e-7)


@DTYPES
@pytest.mark.parametrize(
    "sigma_big,delta",
    [(1e6, 10.0), (1e6, 1e4), (float("inf"), 1.0)],
    ids=["tau1e7", "tau1e10", "tau_inf"],
)
def test_translucent_sample_in_front_of_a_huge_optical_depth_keeps_its_transmittance(dtype, sigma_big, delta):
    """tau = [0.5, huge]: the opaque second sample gets T = e^-0.5, not 1 (weights sum to 1, never 1.39 or 2).

    Regression: the exclusive sum was cumsum(tau) - tau, which cancels catastrophically once tau_i dwarfs the sum
    in front of it (0.5 + 1e7 rounds to 1e7 in float32) and is inf - inf = NaN for an infinite density (an fp16
    density overflow).
    """
    sigma = torch.tensor([[0.5 / delta, sigma_big, 3.0]], dtype=dtype, requires_grad=True)
    deltas = torch.full((1, 3), delta, dtype=dtype)
    w, _ = render_weights(sigma, deltas)
    expected = torch.tensor([[1 - math.exp(-0.5), math.exp(-0.5), 0.0]], dtype=dtype)
    torch.testing.assert_close(w, expected, rtol=0, atol=1e-6)
    assert float(w.sum()) <= 1.0 + 1e-6
    (g,) = torch.autograd.grad(w.sum(), sigma)
    assert finite(g)


@DTYPES
def test_long_ray_of_ten_thousand_units(dtype):
    """A ray 1e4 units long with 1e4 unit steps and a thin medium (total tau = 10): cumsum/exp stay accurate."""
    t_min, t_max = torch.zeros(1, dtype=dtype), torch.full((1,), 1e4, dtype=dtype)
    z, deltas, valid = stratified_samples(t_min, t_max, 1.0, 10001)
    assert int(valid.sum()) == 10000 and float(deltas[valid].min()) == 1.0 and float(deltas[~valid].max()) == 0.0
    assert float(z[0, -2]) == 9999.5
    sigma = torch.full_like(z, 1e-3).requires_grad_()
    w, _ = render_weights(sigma * valid, deltas)
    torch.testing.assert_close(w.double(), reference_weights(sigma * valid, deltas), rtol=1e-4, atol=1e-9)
    assert abs(float(w.sum()) - (1 - math.exp(-10.0))) <= 1e-5
    (g,) = torch.autograd.grad(w.sum(), sigma)
    assert finite(g)


@DTYPES
def test_short_ray_of_a_millionth_unit_keeps_tiny_alphas_relative_accurate(dtype):
    """A ray 1e-6 units long with 1e-7 steps keeps its tiny alphas relative-accurate.

    A ray 1e-6 units long (a box corner clipped) with 1e-7 steps: alpha = -expm1(-tau) keeps tau = 1e-10 to
    1e-6 relative precision (1 - exp(-tau) would round to 0 in float32).
    """
    t_min, t_max = torch.zeros(1, dtype=dtype), torch.full((1,), 1e-6, dtype=dtype)
    z, deltas, valid = stratified_samples(t_min, t_max, 1e-7, 12)
    assert int(valid.sum()) == 10
    torch.testing.assert_close(deltas[valid], torch.full((10,), 1e-7, dtype=dtype), rtol=1e-5, atol=0)
    sigma = torch.full_like(z, 1e-3).requires_grad_()
    w, alpha = render_weights(sigma, deltas)
    tau = (sigma * deltas).detach()
    torch.testing.assert_close(alpha[valid], tau[valid], rtol=1e-6, atol=0)
    assert float(alpha[valid].min()) > 0.0
    torch.testing.assert_close(w.double(), reference_weights(sigma, deltas), rtol=1e-6, atol=0)
    (g,) = torch.autograd.grad(w.sum(), sigma)
    assert finite(g) and float(g[valid].min()) > 0.0


@DTYPES
def test_samples_far_from_the_origin(dtype):
    """Samples 1e4 units from the origin with 1e-3 steps: finite deltas within an ulp, weights <= 1.

    Samples at t = 1e4 with step 1e-3 (coarser than float32's spacing there): deltas are finite, non-negative
    and off by at most one ulp(1e4) each; weights stay finite and sum to at most 1.
    """
    t_min = torch.full((1,), 1e4, dtype=dtype)
    t_max = t_min + 0.1
    z, deltas, valid = stratified_samples(t_min, t_max, 1e-3, 120)
    ulp = float(torch.finfo(dtype).eps) * 1e4 * 2
    assert finite(z, deltas) and float(deltas.min()) >= 0.0
    assert float((deltas[valid] - 1e-3).abs().max()) <= ulp
    w, _ = render_weights(torch.full_like(z, 1e6), deltas)
    assert finite(w) and float(w.sum()) <= 1.0 + 1e-6 and float(w.min()) >= 0.0


# -----------------------------------------------------------------------------------------------------------------
# Properties
# -----------------------------------------------------------------------------------------------------------------

_log_sigma = st.one_of(st.just(None), st.floats(-6, 6))  # None: exactly zero density
_log_delta = st.floats(-6, 4)  # t ranges from 1e-6 to 1e4 per sample


@settings(max_examples=30, deadline=None)
@given(
    log_sigma=st.lists(st.lists(_log_sigma, min_size=12, max_size=12), min_size=1, max_size=3),
    log_delta=st.lists(_log_delta, min_size=12, max_size=12),
    n=st.integers(1, 12),
    f64=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_renderer_invariants(log_sigma, log_delta, n, f64, seed):
    """Property: weights in [0, 1] sum to <= 1, transmittance monotone, colour in the convex hull.

    For densities 0 .. 1e6 and deltas 1e-6 .. 1e4: weights in [0, 1] summing to <= 1, equal to the float64
    reference; residual transmittance 1 - sum_{j<i} w_j monotone in [0, 1]; the colour within the per-channel
    hull of the sample colours and the background; finite gradients.
    """
    dtype = torch.float64 if f64 else torch.float32
    eps = 1e-12 if f64 else 1e-6
    sigma = torch.tensor([[0.0 if v is None else 10.0**v for v in row[:n]] for row in log_sigma], dtype=dtype)
    deltas = torch.tensor([10.0**v for v in log_delta[:n]], dtype=dtype).expand_as(sigma)
    sigma.requires_grad_()
    w, alpha = render_weights(sigma, deltas)
    assert finite(w, alpha)
    assert float(w.min()) >= 0.0 and float(w.max()) <= 1.0 and float(alpha.max()) <= 1.0
    assert float(w.sum(-1).max()) <= 1.0 + eps
    torch.testing.assert_close(w.double(), reference_weights(sigma, deltas), rtol=0, atol=10 * eps)
    residual = 1.0 - torch.cumsum(w, -1)
    assert float(residual.min()) >= -eps and float(residual.max()) <= 1.0
    assert bool((residual[:, 1:] <= residual[:, :-1] + eps).all())
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(*sigma.shape, 3, generator=g, dtype=dtype).requires_grad_()
    bg = torch.rand(sigma.shape[0], 3, generator=g, dtype=dtype)
    color, acc, depth = composite(w, rgb, torch.cumsum(deltas, -1), bg)
    hull = torch.cat([rgb.detach(), bg[:, None, :]], dim=1)
    assert bool((color >= hull.amin(1) - eps).all()) and bool((color <= hull.amax(1) + eps).all())
    assert float(acc.max()) <= 1.0 + eps and finite(depth)
    gs, gr = torch.autograd.grad(color.sum() + acc.sum(), [sigma, rgb])
    assert finite(gs, gr)
