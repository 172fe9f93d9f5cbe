"""The compiled TV (value and gradient in one pass) equals its PyTorch twin: planes (1, C, H, W) and subband maps
(1, C, 6, H, W, 2) of odd, thin, single-texel and vector-loop sizes, both time-axis weights, float32 and float64, a
non-contiguous input; a subband map's TV is the TV of its (1, 12 C, H, W) rearrangement; and the field's TV loss
uses it on CPU; the loss weight applied in the kernel equals the weighted twin."""

import pytest
import torch

from darenerf_plugin.kernels import native
from darenerf_plugin.kernels.regularizers import total_variation, total_variation_reference

pytestmark = pytest.mark.skipif(not native.available(), reason="native kernel not buildable here")

SHAPES = [(1, 5, 7, 9), (1, 3, 1, 6), (1, 3, 6, 1), (1, 2, 2, 2), (1, 1, 1, 1), (1, 4, 6, 5, 7, 2),
          (1, 2, 6, 1, 3, 2), (1, 2, 6, 3, 1, 2), (1, 1, 6, 2, 2, 2),
          # rows long enough for the kernel's vector loop, with a tail after it: 37, 64 and 42 values
          (1, 3, 5, 37), (1, 2, 3, 64), (1, 2, 6, 4, 21, 2)]


def _grad(fn, x, width_weight):
    x = x.detach().clone().requires_grad_()
    value = fn(x, width_weight)
    if not value.requires_grad:  # the twin's TV of a single texel is a constant 0
        return value.detach(), torch.zeros_like(x)
    (g,) = torch.autograd.grad(3.0 * value, x)
    return value.detach(), g


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 1e-5)], ids=["f64", "f32"])
@pytest.mark.parametrize("width_weight", [1.0, 2.0])
@pytest.mark.parametrize("shape", SHAPES, ids=[str(s) for s in SHAPES])
def test_native_tv_equals_the_reference_twin(shape, width_weight, dtype, tol):
    x = torch.randn(shape, generator=torch.Generator().manual_seed(len(shape) * 7 + shape[1]), dtype=dtype)
    v_native, g_native = _grad(native_tv, x, width_weight)
    v_ref, g_ref = _grad(total_variation_reference, x, width_weight)
    torch.testing.assert_close(v_native, v_ref, rtol=tol, atol=tol)
    scale = float(g_ref.abs().max()) or 1.0
    torch.testing.assert_close(g_native, g_ref, rtol=0, atol=tol * scale)
    # no gradient wanted: the same value, and nothing kept for a backward
    with torch.no_grad():
        torch.testing.assert_close(native_tv(x, width_weight), v_ref, rtol=tol, atol=tol)


def native_tv(x, width_weight):
    assert x.device.type == "cpu"
    return total_variation(x, width_weight)


def test_the_dispatch_takes_the_compiled_kernel_on_cpu():
    x = torch.randn(1, 3, 5, 6, requires_grad=True)
    assert total_variation(x).grad_fn.name().endswith("TotalVariationBackward")
    assert total_variation_reference(x).grad_fn.name() != total_variation(x).grad_fn.name()


def test_golden_values_of_a_two_by_two_plane():
    """P = [[0, 1], [2, 4]]: dH = (2, 3), dW = (1, 2): 2 * (13 / 2 + w * 5 / 2) = 18 (w = 1), 23 (w = 2). The
    gradient of a texel is 2 * (2 / 2) * (its difference to the texel above - to the one below) plus the same
    across: (0, 0) -2 * 2 - 2 * 1 = -6, (0, 1) -2 * 3 + 2 * 1 = -4, (1, 0) 2 * 2 - 2 * 2 = 0, (1, 1) 2 * 3 + 2 * 2
    = 10 (they sum to 0: TV does not see a constant)."""
    p = torch.tensor([[[[0.0, 1.0], [2.0, 4.0]]]], dtype=torch.float64, requires_grad=True)
    assert float(total_variation(p.detach())) == 18.0 and float(total_variation(p.detach(), 2.0)) == 23.0
    (g,) = torch.autograd.grad(total_variation(p), p)
    torch.testing.assert_close(g, torch.tensor([[[[-6.0, -4.0], [0.0, 10.0]]]], dtype=torch.float64))


@pytest.mark.parametrize("outer", [1.0, 3.0], ids=["summed as it is", "scaled again"])
@pytest.mark.parametrize("shape", [(1, 5, 7, 9), (1, 4, 6, 5, 7, 2)], ids=["plane", "subband map"])
def test_the_loss_weight_scales_value_and_gradient_in_the_kernel(shape, outer):
    """weight * TV with its gradient from the kernel's forward: equal to the twin's, whether the backward gets 1
    (the saved gradient handed on as it is) or another factor (scaled), and to weight times the unweighted TV."""
    x = torch.randn(shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    w = 0.37
    got = {}
    for name, fn in (("kernel", total_variation), ("twin", total_variation_reference)):
        leaf = x.clone().requires_grad_()
        value = fn(leaf, 2.0, w)
        (outer * value + 0.0 * leaf.sum()).backward()  # a second term, as the field's loss sums several
        got[name] = (value.detach(), leaf.grad)
    torch.testing.assert_close(got["kernel"][0], got["twin"][0], rtol=1e-12, atol=0)
    torch.testing.assert_close(got["kernel"][1], got["twin"][1], rtol=1e-12, atol=1e-15)
    torch.testing.assert_close(got["kernel"][0], w * total_variation(x, 2.0), rtol=1e-12, atol=0)
    _, g_unweighted = _grad(native_tv, x, 2.0)  # d(3 * TV) / dx
    torch.testing.assert_close(got["kernel"][1], (outer * w / 3.0) * g_unweighted, rtol=1e-12, atol=1e-15)


def test_golden_values_of_a_weighted_two_by_two_plane():
    """The plane above with weight 0.5: half of 18, half of each gradient value."""
    p = torch.tensor([[[[0.0, 1.0], [2.0, 4.0]]]], dtype=torch.float64, requires_grad=True)
    value = total_variation(p, 1.0, 0.5)
    assert float(value.detach()) == 9.0
    value.backward()
    torch.testing.assert_close(p.grad, torch.tensor([[[[-3.0, -2.0], [0.0, 5.0]]]], dtype=torch.float64))


def test_subband_map_tv_is_the_tv_of_its_rearranged_maps():
    h = torch.randn(1, 3, 6, 5, 4, 2, dtype=torch.float64)
    flat = h.permute(0, 1, 2, 5, 3, 4).reshape(1, 36, 5, 4)
    torch.testing.assert_close(total_variation(h, 2.0), total_variation_reference(flat, 2.0), rtol=1e-12, atol=0)


def test_a_non_contiguous_plane_gives_the_contiguous_result():
    base = torch.randn(1, 4, 9, 8, dtype=torch.float64)
    view = base.transpose(-1, -2)  # (1, 4, 8, 9), not contiguous
    assert not view.is_contiguous()
    v, g = _grad(native_tv, view, 2.0)
    v_ref, g_ref = _grad(total_variation_reference, view.contiguous(), 2.0)
    torch.testing.assert_close(v, v_ref, rtol=1e-12, atol=0)
    torch.testing.assert_close(g, g_ref, rtol=0, atol=1e-12)


def test_other_layouts_are_refused_with_their_shape():
    from darenerf_plugin.kernels.regularizers import _tv_layout

    assert _tv_layout(torch.zeros(1, 3, 6, 4, 5, 2)) == (18, 4, 5, 2)
    assert _tv_layout(torch.zeros(1, 3, 4, 5)) == (3, 4, 5, 1)
    for shape in [(1, 3, 5), (1, 3, 5, 4, 5, 2), (1, 3, 6, 4, 5, 3)]:
        with pytest.raises(ValueError, match=str(shape).replace("(", r"\(").replace(")", r"\)")):
            _tv_layout(torch.zeros(shape))
