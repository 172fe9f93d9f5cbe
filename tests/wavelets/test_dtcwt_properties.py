"""Properties of our DTCWT that need no oracle: perfect reconstruction, adjoints (gradcheck), hand-computed golden
values, dtype policy, input validation, modules and their (empty) state_dict, CPU chunking, CUDA parity."""

from __future__ import annotations

import ast
import doctest
import importlib
import pathlib

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torch import nn

import darenerf_plugin.wavelets as wv
from darenerf_plugin.wavelets import (
    BIORT_NAMES,
    QSHIFT_NAMES,
    DTCWTForward,
    DTCWTInverse,
    dtcwt_forward,
    dtcwt_inverse,
    highpass_shapes,
)
from darenerf_plugin.wavelets import lowlevel
from tests.conftest import rejected, requires_cuda


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max())


def flat(low: torch.Tensor, highs: list[torch.Tensor]) -> tuple[torch.Tensor, ...]:
    return (low, *highs)


# ---------------------------------------------------------------------------------------------------------------
# Perfect reconstruction
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)], ids=["f64", "f32"])
@pytest.mark.parametrize("biort", BIORT_NAMES)
def test_perfect_reconstruction(biort: str, dtype: torch.dtype, tol: float) -> None:
    g = torch.Generator().manual_seed(0)
    for qshift in QSHIFT_NAMES:
        for h, w in [(64, 48), (63, 50), (66, 50), (17, 23)]:
            x = torch.randn(2, 3, h, w, generator=g, dtype=dtype)
            for levels in (1, 2, 3):
                low, highs = dtcwt_forward(x, levels, biort, qshift)
                y = dtcwt_inverse(low, highs, biort, qshift)
                assert y.shape == (2, 3, h + h % 2, w + w % 2)
                assert rel(y[..., :h, :w], x) <= tol, (qshift, h, w, levels)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    levels=st.integers(1, 3),
    biort=st.sampled_from(BIORT_NAMES),
    qshift=st.sampled_from(QSHIFT_NAMES),
    seed=st.integers(0, 2**31 - 1),
    a=st.floats(-3, 3),
    b=st.floats(-3, 3),
)
def test_linearity_and_reconstruction_random_shapes(h, w, levels, biort, qshift, seed, a, b) -> None:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, 2, h, w, generator=g, dtype=torch.float64)
    z = torch.randn(1, 2, h, w, generator=g, dtype=torch.float64)
    fx, fz = dtcwt_forward(x, levels, biort, qshift), dtcwt_forward(z, levels, biort, qshift)
    fmix = dtcwt_forward(a * x + b * z, levels, biort, qshift)
    for m, p, q in zip(flat(*fmix), flat(*fx), flat(*fz)):
        assert torch.allclose(m, a * p + b * q, rtol=0, atol=1e-11)
    assert [tuple(t.shape[3:5]) for t in fx[1]] == highpass_shapes(h, w, levels)[:-1]
    assert tuple(fx[0].shape[2:]) == highpass_shapes(h, w, levels)[-1]
    y = dtcwt_inverse(*fx, biort, qshift)
    assert torch.allclose(y[..., :h, :w], x, rtol=0, atol=1e-11)
    # Odd sizes: the reference duplicates the last row / column, so that is what comes back.
    if h % 2:
        assert torch.allclose(y[..., h, :w], x[..., h - 1, :], rtol=0, atol=1e-11)
    if w % 2:
        assert torch.allclose(y[..., :h, w], x[..., :, w - 1], rtol=0, atol=1e-11)


# ---------------------------------------------------------------------------------------------------------------
# Autograd
# ---------------------------------------------------------------------------------------------------------------

GRAD_CASES = [
    (1, (1, 2, 6, 8), "near_sym_a", "qshift_a"),
    (1, (1, 1, 5, 7), "antonini", "qshift_a"),  # odd size: the duplicated row / column is part of the graph
    (2, (1, 1, 9, 10), "near_sym_b", "qshift_c"),  # pad-to-4 at level 2, q-shift with m/2 even
    (2, (1, 1, 8, 8), "legall", "qshift_d"),
]


@pytest.mark.parametrize("levels,shape,biort,qshift", GRAD_CASES)
def test_gradcheck_forward(levels, shape, biort, qshift) -> None:
    x = torch.randn(*shape, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: flat(*dtcwt_forward(t, levels, biort, qshift)), (x,))


@pytest.mark.parametrize("levels,shape,biort,qshift", GRAD_CASES)
def test_gradcheck_inverse(levels, shape, biort, qshift) -> None:
    low, highs = dtcwt_forward(torch.randn(*shape, dtype=torch.float64), levels, biort, qshift)
    inputs = tuple(t.clone().requires_grad_() for t in (low, *highs))
    assert torch.autograd.gradcheck(lambda lo, *hs: dtcwt_inverse(lo, list(hs), biort, qshift), inputs)


def test_gradgradcheck_level1() -> None:
    """The level-1 autograd Functions' backwards are themselves differentiable (each is the other's Function)."""
    x = torch.randn(1, 1, 6, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradgradcheck(lambda t: flat(*dtcwt_forward(t, 1)), (x,))
    low, highs = dtcwt_forward(x.detach(), 1)
    inputs = (low.clone().requires_grad_(), highs[0].clone().requires_grad_())
    assert torch.autograd.gradgradcheck(lambda lo, hp: dtcwt_inverse(lo, [hp]), inputs)


def test_gradient_of_inverse_is_forward_for_symmetric_filters() -> None:
    """Backward of the inverse = forward transform run with the synthesis filters (adjoint), checked numerically
    through <inverse(c), y> = <c, inverse^T(y)>."""
    low, highs = dtcwt_forward(torch.randn(1, 3, 12, 10, dtype=torch.float64), 1)
    low.requires_grad_()
    highs[0].requires_grad_()
    y = torch.randn(1, 3, 12, 10, dtype=torch.float64)
    (dtcwt_inverse(low, highs) * y).sum().backward()
    lhs = (dtcwt_inverse(low, highs) * y).sum()
    rhs = (low.grad * low).sum() + (highs[0].grad * highs[0]).sum()
    assert torch.allclose(lhs, rhs, rtol=1e-12, atol=0)


# ---------------------------------------------------------------------------------------------------------------
# Golden values, worked out by hand
# ---------------------------------------------------------------------------------------------------------------

# near_sym_a synthesis lowpass g0o = [-3, -15, 73, 170, 73, -15, -3] / 280 (the stored values -0.0107142857...,
# -0.0535714285..., 0.2607142857..., 0.6071428571... are exactly these fractions), DC gain 280 / 280 = 1;
# analysis lowpass h0o = [-1, 5, 12, 5, -1] / 20.
G0 = [-3.0, -15.0, 73.0, 170.0, 73.0, -15.0, -3.0]


def test_golden_filter_values() -> None:
    f = wv.get_biort("near_sym_a", torch.float64)
    assert torch.allclose(f.g0o, torch.tensor(G0, dtype=torch.float64) / 280, rtol=0, atol=1e-16)
    assert torch.allclose(f.h0o, torch.tensor([-1.0, 5, 12, 5, -1], dtype=torch.float64) / 20, rtol=0, atol=1e-16)


def test_golden_lowpass_only_inverse_edge_delta() -> None:
    """Zero highpass, lowpass (4 x 6) with ones in column 0 and zeros elsewhere (a 1-D delta on every row).

    Along H every column is constant and g0o has DC gain 1, so the columns stay as they are. Along W, with the
    half-sample symmetric extension ``v[-1] = v[0], v[-2] = v[1], ...``, the delta at j = 0 is seen at j = 0 and at
    j = -1, so y[n] = g(n) + g(n + 1) with g(t) = g0o[t + 3]:
        y[0] = (170 + 73) / 280 = 243/280
        y[1] = ( 73 - 15) / 280 =  58/280
        y[2] = (-15 -  3) / 280 = -18/280
        y[3] = ( -3 +  0) / 280 =  -3/280
        y[4] = y[5] = 0                      (sum 280/280 = 1: the extension keeps the DC gain)
    """
    low = torch.zeros(1, 1, 4, 6, dtype=torch.float64)
    low[..., 0] = 1.0
    out = dtcwt_inverse(low, [torch.zeros(1, 1, 6, 2, 3, 2, dtype=torch.float64)])
    row = torch.tensor([243.0, 58.0, -18.0, -3.0, 0.0, 0.0], dtype=torch.float64) / 280
    assert torch.allclose(out[0, 0], row.expand(4, 6), rtol=0, atol=1e-15)
    # None means "all zeros" and gives the same.
    assert torch.equal(dtcwt_inverse(low, [None]), out)


def test_golden_lowpass_only_inverse_8x8_deltas() -> None:
    """Zero highpass, 8 x 8 lowpass with a unit delta: the output is the separable product of 1-D responses.

    Interior delta at (4, 3): column response g(i - 4) = [0, -3, -15, 73, 170, 73, -15, -3] / 280, row response
    g(j - 3) = [-3, -15, 73, 170, 73, -15, -3, 0] / 280. Corner delta at (7, 0): the symmetric extension folds the
    taps that leave the image back in: column (bottom edge) [0, 0, 0, 0, -3, -18, 58, 243] / 280, row (left edge)
    [243, 58, -18, -3, 0, 0, 0, 0] / 280.
    """
    hp = [torch.zeros(1, 1, 6, 4, 4, 2, dtype=torch.float64)]
    cases = [
        ((4, 3), [0, -3, -15, 73, 170, 73, -15, -3], [-3, -15, 73, 170, 73, -15, -3, 0]),
        ((7, 0), [0, 0, 0, 0, -3, -18, 58, 243], [243, 58, -18, -3, 0, 0, 0, 0]),
    ]
    for (i, j), col, row in cases:
        low = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
        low[0, 0, i, j] = 1.0
        expected = torch.outer(torch.tensor(col, dtype=torch.float64), torch.tensor(row, dtype=torch.float64))
        assert torch.allclose(dtcwt_inverse(low, hp)[0, 0], expected / 280**2, rtol=0, atol=1e-15)


def test_golden_forward_interior_delta() -> None:
    """J = 1 forward of an 8 x 8 delta at (4, 3): the lowpass is h0o (x) h0o centred there (no decimation)."""
    x = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
    x[0, 0, 4, 3] = 1.0
    low, _ = dtcwt_forward(x, 1)
    col = torch.tensor([0, 0, -1, 5, 12, 5, -1, 0], dtype=torch.float64) / 20
    row = torch.tensor([0, -1, 5, 12, 5, -1, 0, 0], dtype=torch.float64) / 20
    assert torch.allclose(low[0, 0], torch.outer(col, row), rtol=0, atol=1e-15)


@pytest.mark.parametrize("biort", BIORT_NAMES)
def test_constant_plane(biort: str) -> None:
    """DC gain 1 at level 1: a constant lowpass with zero highpass decodes to the same constant. A constant image has
    a constant lowpass and (numerically) zero highpass at every level; the q-shift lowpass filters have DC gain
    sqrt(2) (orthonormal), so each level >= 2 doubles the 2-D lowpass, as in the reference."""
    low = torch.full((1, 2, 10, 14), 0.75, dtype=torch.float64)
    out = dtcwt_inverse(low, [torch.zeros(1, 2, 6, 5, 7, 2, dtype=torch.float64)], biort)
    assert torch.allclose(out, torch.full_like(out, 0.75), rtol=0, atol=1e-14)
    lo, highs = dtcwt_forward(torch.full((1, 1, 24, 20), -2.0, dtype=torch.float64), 3, biort)
    assert torch.allclose(lo, torch.full_like(lo, -2.0 * 2**2), rtol=0, atol=1e-13)
    assert highs[0].abs().max() < 1e-13
    # The stored q-shift highpass taps are rounded: sum(h1a) = 3.7e-8 for qshift_a (1e-5 for qshift_d), so the
    # reference's levels >= 2 leak that much DC too (checked against dtcwt: 1.47e-7 and 2.94e-7 here).
    assert all(hp.abs().max() < 1e-6 for hp in highs[1:])


# ---------------------------------------------------------------------------------------------------------------
# Dtypes
# ---------------------------------------------------------------------------------------------------------------


def test_float32_agrees_with_float64() -> None:
    x = torch.randn(2, 3, 64, 48, dtype=torch.float64)
    for levels in (1, 2, 3):
        lo64, hs64 = dtcwt_forward(x, levels)
        lo32, hs32 = dtcwt_forward(x.float(), levels)
        for a, b in zip(flat(lo32, hs32), flat(lo64, hs64)):
            assert a.dtype == torch.float32
            assert rel(a.double(), b) <= 1e-6
        assert rel(dtcwt_inverse(lo32, hs32).double(), dtcwt_inverse(lo64, hs64)) <= 1e-6


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=["f16", "bf16"])
def test_half_precision_is_computed_in_float32(dtype: torch.dtype) -> None:
    """Documented policy: float16 / bfloat16 are upcast to float32 internally and the results cast back, so they are
    exactly the float32 results rounded to the input dtype."""
    x = torch.randn(1, 3, 16, 20).to(dtype)
    lo, hs = dtcwt_forward(x, 2)
    lo32, hs32 = dtcwt_forward(x.float(), 2)
    for a, b in zip(flat(lo, hs), flat(lo32, hs32)):
        assert a.dtype == dtype
        assert torch.equal(a, b.to(dtype))
    y = dtcwt_inverse(lo, hs)
    assert y.dtype == dtype
    assert torch.equal(y, dtcwt_inverse(lo.float(), [h.float() for h in hs]).to(dtype))
    xg = x.clone().requires_grad_()
    dtcwt_inverse(*dtcwt_forward(xg, 1)).float().square().sum().backward()
    assert xg.grad is not None and xg.grad.dtype == dtype and torch.isfinite(xg.grad.float()).all()


def test_autocast_does_not_lower_precision() -> None:
    x = torch.randn(1, 2, 16, 16)
    expected = dtcwt_forward(x, 2)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = dtcwt_forward(x, 2)
        back = dtcwt_inverse(*got)
    for a, b in zip(flat(*got), flat(*expected)):
        assert a.dtype == torch.float32 and torch.equal(a, b)
    assert back.dtype == torch.float32 and torch.allclose(back, x, atol=1e-5)


@pytest.mark.parametrize("dtype", [torch.int64, torch.complex64, torch.bool])
def test_unsupported_dtypes_are_rejected(dtype: torch.dtype) -> None:
    with pytest.raises(ValueError, match=str(dtype).replace("torch.", "")):
        dtcwt_forward(torch.zeros(1, 1, 4, 4, dtype=dtype))
    with pytest.raises(ValueError, match=str(dtype).replace("torch.", "")):
        dtcwt_inverse(torch.zeros(1, 1, 4, 4, dtype=dtype), [None])


# ---------------------------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------------------------


def test_forward_validation() -> None:
    with pytest.raises(ValueError, match=r"\(2, 16, 16\)"):
        dtcwt_forward(torch.zeros(2, 16, 16))
    with pytest.raises(ValueError, match=r"\(1, 1, 0, 4\)"):
        dtcwt_forward(torch.zeros(1, 1, 0, 4))
    for bad in (0, -1, True, 1.5, "2"):
        with rejected("levels"):
            dtcwt_forward(torch.zeros(1, 1, 8, 8), bad)  # type: ignore[arg-type]
    with rejected("near_sym_a, near_sym_b, antonini, legall"):
        dtcwt_forward(torch.zeros(1, 1, 8, 8), biort="near_sym_c")  # type: ignore[arg-type]
    with rejected("qshift_a, qshift_b, qshift_c, qshift_d"):
        dtcwt_forward(torch.zeros(1, 1, 8, 8), qshift="qshift_06")  # type: ignore[arg-type]
    with rejected("torch.Tensor"):
        dtcwt_forward([[1.0]])  # type: ignore[arg-type]


def test_inverse_validation() -> None:
    low, highs = dtcwt_forward(torch.randn(1, 2, 32, 32), 2)
    with pytest.raises(ValueError, match="empty"):
        dtcwt_inverse(low, [])
    with rejected(r"\(1, 2, 6, 16, 16, 2\)"):
        dtcwt_inverse(low, highs[0])  # a tensor, not a list
    with pytest.raises(ValueError, match=r"\(2, 16, 16\)"):
        dtcwt_inverse(low[0], highs)
    with pytest.raises(ValueError, match=r"\(1, 2, 6, 8, 8\)"):
        dtcwt_inverse(low, [highs[0], highs[1][..., 0]])
    with pytest.raises(ValueError, match=r"\(1, 3, 6, 8, 8, 2\)"):
        dtcwt_inverse(low, [highs[0], torch.zeros(1, 3, 6, 8, 8, 2)])  # channel count differs
    # Lowpass does not fit the coarsest band: the message quotes both shapes.
    with pytest.raises(ValueError, match=r"\(1, 2, 16, 18\).*\(1, 2, 6, 8, 8, 2\)"):
        dtcwt_inverse(torch.zeros(1, 2, 16, 18), highs)
    # A finer band that does not chain with the level above it.
    with pytest.raises(ValueError, match=r"highpasses\[0\] of shape \(1, 2, 6, 12, 16, 2\)"):
        dtcwt_inverse(low, [torch.zeros(1, 2, 6, 12, 16, 2), highs[1]])
    with pytest.raises(ValueError, match="dtype"):
        dtcwt_inverse(low, [highs[0].double(), highs[1]])
    with rejected("even"):
        dtcwt_inverse(torch.zeros(1, 1, 5, 4), [None])


def test_inverse_accepts_none_and_crops_forward_padding() -> None:
    x = torch.randn(1, 1, 66, 50, dtype=torch.float64)  # 66 and 50 are not multiples of 4: padded at level 2
    low, highs = dtcwt_forward(x, 2)
    assert tuple(low.shape[2:]) == (34, 26) and tuple(highs[0].shape[3:5]) == (33, 25)
    assert torch.allclose(dtcwt_inverse(low, highs), x, atol=1e-12)
    assert torch.equal(dtcwt_inverse(low, [highs[0], None]), dtcwt_inverse(low, [highs[0], torch.zeros_like(highs[1])]))
    # A None finer band carries no size, so nothing is cropped above it: zeros of the uncropped size (34, 26).
    y = dtcwt_inverse(low, [None, highs[1]])
    assert y.shape == (1, 1, 68, 52)
    assert torch.equal(y, dtcwt_inverse(low, [torch.zeros(1, 1, 6, 34, 26, 2, dtype=torch.float64), highs[1]]))


def test_non_contiguous_inputs() -> None:
    x = torch.randn(2, 3, 20, 24, dtype=torch.float64)
    xt = x.transpose(2, 3).contiguous().transpose(2, 3)  # same values, column-major
    for a, b in zip(flat(*dtcwt_forward(xt, 2)), flat(*dtcwt_forward(x, 2))):
        assert torch.equal(a, b)
    low, highs = dtcwt_forward(x, 1)
    big = torch.zeros(2, 3, 6, 10, 12, 4, dtype=torch.float64)
    big[..., ::2] = highs[0]
    assert torch.equal(dtcwt_inverse(low, [big[..., ::2]]), dtcwt_inverse(low, highs))


# ---------------------------------------------------------------------------------------------------------------
# Batching / chunking, tiny sizes
# ---------------------------------------------------------------------------------------------------------------


def test_concatenated_planes_equal_separate_calls() -> None:
    """Decoding many equal-size planes in one call (concatenated along C) is the same as one call per plane."""
    planes = [torch.randn(1, c, 24, 20, dtype=torch.float64) for c in (5, 1, 7)]
    low, highs = dtcwt_forward(torch.cat(planes, 1), 1)
    offset = 0
    for p in planes:
        lo_p, hs_p = dtcwt_forward(p, 1)
        sl = slice(offset, offset + p.shape[1])
        assert torch.allclose(low[:, sl], lo_p, rtol=0, atol=1e-14)
        assert torch.allclose(highs[0][:, sl], hs_p[0], rtol=0, atol=1e-14)
        offset += p.shape[1]


@pytest.mark.parametrize("budget", [1, 40_000])
def test_cpu_chunking_is_invisible(monkeypatch: pytest.MonkeyPatch, budget: int) -> None:
    """Values and gradients do not depend on how many planes a CPU chunk holds (levels 1 and 2)."""
    x = torch.randn(3, 5, 18, 14, dtype=torch.float64, requires_grad=True)

    def run() -> tuple[torch.Tensor, ...]:
        x.grad = None
        low, highs = dtcwt_forward(x, 2)
        (dtcwt_inverse(low, highs) ** 2).sum().backward()
        return low.detach(), highs[0].detach(), highs[1].detach(), x.grad.clone()

    ref = run()
    monkeypatch.setattr(lowlevel, "CPU_CHUNK_BYTES", budget)  # 1 or 2 planes per chunk (default: 8)
    for a, b in zip(run(), ref):
        assert torch.allclose(a, b, rtol=0, atol=1e-13)


def test_images_smaller_than_the_filters() -> None:
    """Symmetric extension longer than the signal bounces back and forth (as the reference's reflect does)."""
    for h, w in [(1, 1), (2, 3), (3, 2), (4, 6)]:
        x = torch.randn(1, 1, h, w, dtype=torch.float64)
        for levels in (1, 2, 3):
            low, highs = dtcwt_forward(x, levels, "near_sym_b", "qshift_d")  # 19 / 18 taps
            assert torch.allclose(dtcwt_inverse(low, highs, "near_sym_b", "qshift_d")[..., :h, :w], x, atol=1e-12)


def test_reflect_index_matches_reference_convention() -> None:
    assert lowlevel.reflect_index(3, 4, 2).tolist() == [2, 2, 1, 0, 0, 1, 2, 2, 1]
    assert lowlevel.reflect_index(1, 2, 2).tolist() == [0, 0, 0, 0, 0]
    x = torch.arange(4.0)
    assert lowlevel.sym_pad(x, 0, 2, 2).tolist() == [1.0, 0.0, 0.0, 1.0, 2.0, 3.0, 3.0, 2.0]
    assert lowlevel.sym_pad(x, 0, 6, 0).tolist() == [2.0, 3.0, 3.0, 2.0, 1.0, 0.0, 0.0, 1.0, 2.0, 3.0]


# ---------------------------------------------------------------------------------------------------------------
# Modules
# ---------------------------------------------------------------------------------------------------------------


def test_modules_have_no_state() -> None:
    fwd, inv = DTCWTForward(levels=2, biort="near_sym_b", qshift="qshift_b"), DTCWTInverse("near_sym_b", "qshift_b")
    assert fwd.state_dict() == {} and inv.state_dict() == {}
    assert list(fwd.buffers()) == [] and list(inv.parameters()) == []

    class Holder(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.coeffs = nn.Parameter(torch.zeros(1, 2, 8, 8))
            self.inv = DTCWTInverse()

    assert list(Holder().state_dict()) == ["coeffs"]
    x = torch.randn(1, 2, 16, 12, dtype=torch.float64)
    fwd, inv = fwd.double(), inv.double()  # nothing to convert: filters follow the input's dtype
    assert torch.allclose(inv(*fwd(x)), x, atol=1e-12)
    assert "levels=2" in repr(fwd) and "near_sym_b" in repr(inv)
    with rejected("valid names"):
        DTCWTInverse(biort="farras")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="levels"):
        DTCWTForward(levels=0)


def test_runtime_does_not_import_reference_packages() -> None:
    pkg = pathlib.Path(wv.__file__).parent
    for path in pkg.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                assert n.split(".")[0] not in {"dtcwt", "pytorch_wavelets", "numpy"}, f"{path.name} imports {n}"


@pytest.mark.parametrize("module", ["__init__", "filters", "lowlevel", "transform", "modules"])
def test_docstring_examples(module: str) -> None:
    name = "darenerf_plugin.wavelets" + ("" if module == "__init__" else f".{module}")
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0


# ---------------------------------------------------------------------------------------------------------------
# CUDA (skipped without a GPU)
# ---------------------------------------------------------------------------------------------------------------


@requires_cuda
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
def test_cuda_matches_cpu(dtype: torch.dtype) -> None:
    x = torch.randn(2, 5, 30, 26, dtype=torch.float64)
    for levels in (1, 3):
        cpu = dtcwt_forward(x.to(dtype), levels)
        xg = x.to("cuda", dtype).requires_grad_()
        gpu = dtcwt_forward(xg, levels)
        tol = 1e-12 if dtype == torch.float64 else (1e-5 if dtype == torch.float32 else 2e-3)
        for a, b in zip(flat(*gpu), flat(*cpu)):
            assert a.device.type == "cuda" and a.dtype == dtype
            assert rel(a.cpu().double(), b.double()) <= tol
        y = dtcwt_inverse(*gpu)
        assert rel(y[..., :30, :26].cpu().double(), x.to(dtype).double()) <= tol * 10
        y.float().square().sum().backward()
        assert xg.grad is not None and xg.grad.device.type == "cuda"

