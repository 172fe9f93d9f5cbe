"""Straight-through masks (planes/masks.py, DaReNeRF-S) with logits far from zero, exactly zero and infinite, alone
and inside DarePlanes."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from darenerf_plugin.planes.dare import DarePlaneConfig, DarePlanes
from darenerf_plugin.planes.masks import kept_fraction, mask_loss, straight_through_mask

DTYPES = pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16, torch.float16],
                                 ids=["f32", "f64", "bf16", "f16"])

EPS_OF = {torch.float32: 2.0**-23, torch.float64: 2.0**-52, torch.bfloat16: 2.0**-7, torch.float16: 2.0**-10}


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x)) if x > -700 else 0.0


@DTYPES
@pytest.mark.parametrize("logit", [1e4, -1e4, 0.0, -0.0, float("inf"), float("-inf"), 30.0, -30.0],
                         ids=["+1e4", "-1e4", "+0", "-0", "+inf", "-inf", "+30", "-30"])
def test_straight_through_mask_with_saturated_or_zero_logits(dtype, logit):
    """Mask logits of +-1e4, +-0, +-inf, +-30: exact hard values, exact finite gradients.

    Value exactly values * 1[logit >= 0] (-0 counts as kept); d/d values = sigmoid(logit) (1, 0 or 1/2);
    d/d logit = values * sigmoid' (0 when saturated, values / 4 at 0); all finite, no NaN from the sigmoid.
    """
    v = torch.tensor([3.0, -2.5, 0.0, 1e-3], dtype=dtype, requires_grad=True)
    m = torch.full((4,), logit, dtype=dtype, requires_grad=True)
    out = straight_through_mask(v, m)
    keep = 1.0 if logit >= 0 else 0.0  # -0.0 >= 0 is True
    assert torch.equal(out, v.detach() * keep)
    gv, gm = torch.autograd.grad(out, [v, m], torch.ones(4, dtype=dtype))
    assert bool(torch.isfinite(gv).all()) and bool(torch.isfinite(gm).all())
    s = 1.0 if logit == float("inf") else sigmoid(logit)
    eps = EPS_OF[dtype]
    # sigmoid(+-30) is 1 - 9e-14 / 9e-14: within one ulp of 1 / 0 in the small dtypes, hence the absolute eps
    torch.testing.assert_close(gv.double(), torch.full((4,), s, dtype=torch.float64), rtol=eps, atol=eps)
    expected_gm = v.detach().double() * s * (1 - s)
    torch.testing.assert_close(gm.double(), expected_gm, rtol=4 * eps, atol=4 * eps * 3.0)
    if logit in (0.0, float("inf"), float("-inf"), 1e4, -1e4):  # known exactly: 1/4 or 0 times the value
        assert torch.equal(gm, v.detach() * (0.25 if logit == 0 else 0.0))



@settings(max_examples=30, deadline=None)
@given(
    values=st.lists(st.floats(-1e30, 1e30), min_size=1, max_size=16),
    logits=st.lists(st.one_of(st.floats(-1e4, 1e4), st.sampled_from([0.0, -0.0, 1e-30, -1e-30])),
                    min_size=16, max_size=16),
    f64=st.booleans(),
)
def test_straight_through_value_is_bit_exact_for_any_logit(values, logits, f64):
    """The straight-through value equals values * 1[logit >= 0] bit for bit, for any logit.

    v*s + (v*h - v*s) is exactly v*h for every finite value and logit (Sterbenz: v*s and v are within a factor
    of 2 when s >= 1/2), so the forward of a masked plane never carries the soft mask's rounding.
    """
    dtype = torch.float64 if f64 else torch.float32
    v = torch.tensor(values, dtype=dtype)
    m = torch.tensor(logits[: len(values)], dtype=dtype)
    assert torch.equal(straight_through_mask(v, m), v * (m >= 0).to(dtype))


@pytest.mark.parametrize("logit", [1e4, -1e4, 0.0], ids=["+1e4", "-1e4", "0"])
@pytest.mark.parametrize("levels", [1, 2])
def test_dare_planes_with_saturated_masks(logit, levels):
    """DaRe planes with all mask logits at +1e4 / 0 / -1e4 decode exactly the full / zero planes.

    DaReNeRF-S with every logit at +1e4 / 0 decodes exactly the unmasked planes, with -1e4 exactly zero planes;
    mask loss = logit * count, kept fraction 1 or 0; coefficient and logit gradients are finite (logit gradients
    are exactly 0 when saturated).
    """
    torch.manual_seed(0)
    init = [torch.randn(1, 2, 8, 12), torch.randn(1, 3, 4, 4)]
    plain = DarePlanes(DarePlaneConfig(levels=levels), init)
    masked = DarePlanes(DarePlaneConfig(levels=levels, masks=True), init)
    with torch.no_grad():
        for t in masked.mask_logits():
            t.fill_(logit)
    ref = [p.detach() for p in plain.decode()]
    out = masked.decode()
    for a, b in zip(out, ref):
        assert torch.equal(a.detach(), b if logit >= 0 else torch.zeros_like(b))
    n = sum(t.numel() for t in masked.mask_logits())
    assert float(mask_loss(masked.mask_logits()).detach()) == pytest.approx(logit * n, rel=1e-6)
    assert kept_fraction(masked.mask_logits()) == (1.0 if logit >= 0 else 0.0)
    loss = sum((p * torch.randn_like(p)).sum() for p in out)
    grads = torch.autograd.grad(loss, list(masked.parameters()))
    assert all(bool(torch.isfinite(g).all()) for g in grads)
    mask_grads = torch.autograd.grad(sum((p * p).sum() for p in masked.decode()), masked.mask_logits())
    if abs(logit) > 100:
        assert all(float(g.abs().max()) == 0.0 for g in mask_grads)
    else:
        assert any(float(g.abs().max()) > 0.0 for g in mask_grads)
