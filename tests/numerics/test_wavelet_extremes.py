"""Hard cases of the DTCWT (darenerf_plugin/wavelets) that tests/wavelets does not cover: constant planes of odd
and tiny sizes, inputs scaled to 1e-30 .. 1e30 (1e-300 .. 1e300 in float64), half-precision inputs at the edges of
their range, and transform properties at random scales (linearity, reconstruction, adjointness via autograd)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from darenerf_plugin.wavelets import BIORT_NAMES, QSHIFT_NAMES, dtcwt_forward, dtcwt_inverse

DTYPES = pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
EPS = {torch.float32: 2.0**-23, torch.float64: 2.0**-52, torch.float16: 2.0**-10, torch.bfloat16: 2.0**-7}


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    """max |a - b| / max |b|, computed in float64."""
    a, b = a.double(), b.double()
    return float((a - b).abs().max() / b.abs().max())


def flat(low: torch.Tensor, highs: list[torch.Tensor]) -> list[torch.Tensor]:
    return [low, *highs]


def finite(ts) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in ts)


@DTYPES
@pytest.mark.parametrize("levels", [1, 2])
@pytest.mark.parametrize("hw", [(1, 1), (1, 6), (3, 5), (7, 7), (9, 2), (5, 1)],
                         ids=["1x1", "1x6", "3x5", "7x7", "9x2", "5x1"])
def test_constant_plane_of_odd_or_tiny_size(hw, levels, dtype):
    """Constant planes of odd and 1-pixel sizes: constant lowpass, zero highpass, constant inverse.

    Constant in -> constant out on odd / 1-pixel sizes: lowpass = c * 2^(J-1), level-1 highpass zero to
    rounding (level 2 to the stored q-shift taps' 1e-7 DC leak), and the inverse returns c on the padded plane.
    """
    c = -3.25
    x = torch.full((1, 2, *hw), c, dtype=dtype)
    low, highs = dtcwt_forward(x, levels)
    eps = 8 * EPS[dtype] * abs(c)
    assert float((low - c * 2 ** (levels - 1)).abs().max()) <= 4 * eps
    assert float(highs[0].abs().max()) <= eps
    if levels == 2:
        assert float(highs[1].abs().max()) <= 1e-6 * abs(c)
    y = dtcwt_inverse(low, highs)
    assert y.shape[-2:] == (hw[0] + hw[0] % 2, hw[1] + hw[1] % 2)
    assert float((y - c).abs().max()) <= 4 * eps
    # and the gradient of a loss on the decoded constant plane is finite
    xg = x.clone().requires_grad_()
    (g,) = torch.autograd.grad(dtcwt_inverse(*dtcwt_forward(xg, levels)).square().sum(), xg)
    assert finite([g])


SCALES32 = [1e-30, 1e-20, 1e20, 1e30]
SCALES64 = SCALES32 + [1e-300, 1e300]


@pytest.mark.parametrize("levels", [1, 2])
@pytest.mark.parametrize(
    "dtype,scale",
    [(torch.float32, s) for s in SCALES32] + [(torch.float64, s) for s in SCALES64],
    ids=[f"f32-{s:g}" for s in SCALES32] + [f"f64-{s:g}" for s in SCALES64],
)
def test_extreme_magnitudes_stay_relative_accurate(dtype, scale, levels):
    """DTCWT of inputs scaled to 1e-30 .. 1e30 (1e+-300 in float64) stays relative-accurate.

    Inputs scaled by 1e-30 .. 1e30 (float64 also 1e-300 .. 1e300): every coefficient, the reconstruction and
    the input gradient are relative-accurate to a few ulps against the unscaled float64 transform.
    """
    g = torch.Generator().manual_seed(levels)
    x = torch.randn(1, 2, 13, 10, generator=g, dtype=torch.float64)
    ref = flat(*dtcwt_forward(x, levels))
    xs = (x * scale).to(dtype).requires_grad_()
    got = flat(*dtcwt_forward(xs, levels))
    tol = 64 * EPS[dtype]
    for a, b in zip(got, ref):
        assert finite([a]) and rel(a.double() / scale, b) <= tol
    y = dtcwt_inverse(got[0], got[1:])
    assert rel(y[..., :13, :10].double() / scale, x) <= tol
    (gx,) = torch.autograd.grad(y, xs, y.detach() / scale)  # cotangent ~ O(1)
    assert finite([gx]) and float(gx.abs().max()) > 0


@DTYPES
@pytest.mark.parametrize("k", [-100, -60, 60, 100])
def test_power_of_two_scaling_is_exact(dtype, k):
    """DTCWT of 2^k x is exactly 2^k times the DTCWT of x, for k = +-60, +-100.

    Scaling by 2^k only shifts exponents: forward and inverse of 2^k x are 2^k times those of x, bit for bit
    (2^-100 x stays normal in float32, 2^100 x finite).
    """
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, 1, 9, 12, generator=g, dtype=dtype)
    s = 2.0**k
    for a, b in zip(flat(*dtcwt_forward(x * s, 2)), flat(*dtcwt_forward(x, 2))):
        assert torch.equal(a, b * s)
    low, highs = dtcwt_forward(x, 2)
    assert torch.equal(dtcwt_inverse(low * s, [h * s for h in highs]), dtcwt_inverse(low, highs) * s)


@pytest.mark.parametrize(
    "dtype,scale",
    [(torch.bfloat16, 1e30), (torch.bfloat16, 1e-30), (torch.float16, 1e4), (torch.float16, 1e-3)],
    ids=["bf16-1e30", "bf16-1e-30", "f16-1e4", "f16-1e-3"],
)
def test_half_precision_at_the_edges_of_its_range_follows_the_documented_upcast(dtype, scale):
    """float16 / bfloat16 inputs near their range limits give the float32 result rounded, as documented.

    float16 / bfloat16 are computed in float32 and cast back (transform.py): at 1e30 (bfloat16) and 1e4
    (float16, max 65504) the results are exactly the float32 results rounded, finite, and relative-accurate to
    the output dtype's rounding; gradients keep the dtype and stay finite.
    """
    g = torch.Generator().manual_seed(1)
    x = (torch.randn(1, 2, 11, 8, generator=g).clamp(-2.5, 2.5) * scale).to(dtype)
    low, highs = dtcwt_forward(x, 2)
    low32, highs32 = dtcwt_forward(x.float(), 2)
    for a, b in zip(flat(low, highs), flat(low32, highs32)):
        assert a.dtype == dtype and finite([a]) and torch.equal(a, b.to(dtype))
    y = dtcwt_inverse(low, highs)
    assert y.dtype == dtype and finite([y])
    # error: each coefficient and the output rounded once to the dtype (a few ulps of the largest value)
    assert rel(y[..., :11, :8], x) <= 8 * EPS[dtype]
    xg = x.clone().requires_grad_()
    (gx,) = torch.autograd.grad(dtcwt_inverse(*dtcwt_forward(xg, 1)), xg, torch.ones(1, 2, 12, 8, dtype=dtype))
    assert gx.dtype == dtype and finite([gx])


# -----------------------------------------------------------------------------------------------------------------
# Properties at random shapes and scales
# -----------------------------------------------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(
    h=st.integers(1, 24),
    w=st.integers(1, 24),
    levels=st.integers(1, 2),
    biort=st.sampled_from(BIORT_NAMES),
    qshift=st.sampled_from(QSHIFT_NAMES),
    log_scale=st.integers(-30, 30),
    a=st.floats(-4, 4),
    seed=st.integers(0, 2**16),
)
def test_float32_linearity_and_reconstruction_at_random_scales(h, w, levels, biort, qshift, log_scale, a, seed):
    """Property: float32 DTCWT is linear and reconstructs at magnitudes 1e-30 .. 1e30.

    float32 at magnitudes 1e-30 .. 1e30: F(a x + z) = a F(x) + F(z) and inverse(F(x)) = x, both to float32
    round-off relative to the magnitude (tests/wavelets checks float64 at unit scale).
    """
    g = torch.Generator().manual_seed(seed)
    s = 10.0**log_scale
    x = (torch.randn(1, 2, h, w, generator=g, dtype=torch.float64) * s).float()
    z = (torch.randn(1, 2, h, w, generator=g, dtype=torch.float64) * s).float()
    fx, fz = flat(*dtcwt_forward(x, levels, biort, qshift)), flat(*dtcwt_forward(z, levels, biort, qshift))
    fm = flat(*dtcwt_forward(a * x + z, levels, biort, qshift))
    scale = max(abs(a), 1.0) * float(torch.cat([x.flatten(), z.flatten()]).abs().max())
    for m, p, q in zip(fm, fx, fz):
        assert finite([m])
        assert float((m.double() - (a * p.double() + q.double())).abs().max()) <= 1e-5 * scale
    y = dtcwt_inverse(fx[0], fx[1:], biort, qshift)
    assert rel(y[..., :h, :w], x) <= 1e-5


@settings(max_examples=20, deadline=None)
@given(
    h=st.integers(1, 20),
    w=st.integers(1, 20),
    levels=st.integers(1, 2),
    biort=st.sampled_from(BIORT_NAMES),
    qshift=st.sampled_from(QSHIFT_NAMES),
    seed=st.integers(0, 2**16),
)
def test_forward_and_inverse_backward_are_adjoints(h, w, levels, biort, qshift, seed):
    """Property: <F x, y> = <x, F^T y> with F^T from autograd.grad, forward and inverse, J = 1..2.

    <F x, y> = <x, F^T y> with F^T y = autograd.grad(F(x), x, y), for the forward and the inverse transform on
    random odd and even shapes (the level-1 backward is a hand-written Function: it must be the exact adjoint).
    """
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, 2, h, w, generator=g, dtype=torch.float64, requires_grad=True)
    fx = flat(*dtcwt_forward(x, levels, biort, qshift))
    ys = [torch.randn(t.shape, generator=g, dtype=torch.float64) for t in fx]
    (ft_y,) = torch.autograd.grad(fx, x, ys)
    lhs = sum((a * b).sum() for a, b in zip(fx, ys))
    rhs = (x * ft_y).sum()
    norm = (sum(a.square().sum() for a in fx) * sum(b.square().sum() for b in ys)).sqrt()
    assert abs(float(lhs - rhs)) <= 1e-12 * float(norm)
    # the inverse: coefficients c -> image
    cs = [t.detach().clone().requires_grad_() for t in fx]
    img = dtcwt_inverse(cs[0], cs[1:], biort, qshift)
    v = torch.randn(img.shape, generator=g, dtype=torch.float64)
    adj = torch.autograd.grad(img, cs, v)
    lhs = (img * v).sum()
    rhs = sum((c * a).sum() for c, a in zip(cs, adj))
    norm = (sum(c.square().sum() for c in cs) * v.square().sum()).sqrt()
    assert abs(float(lhs - rhs)) <= 1e-12 * float(norm)
