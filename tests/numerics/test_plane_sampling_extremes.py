"""Bilinear plane sampling (kernels/plane_sampling.py) at the smallest and largest plane sizes, with coordinates
exactly on the border, just inside it, far outside it and huge, for every backend, against grid_sample."""

from __future__ import annotations

import pytest
import torch

from darenerf_plugin.kernels import native
from darenerf_plugin.kernels.plane_sampling import sample_plane_reference, sample_planes, sample_planes_at

BACKENDS = ["auto", "native", "embedding_bag"]
# 1 x 1 and 2 x 2 planes, 1-wide TensoRF lines (G x 1) and their transposes, and a 512 x 512 plane (the largest
# configured resolution: HexPlane Plenoptic's final 512^3 grid)
SIZES = [(1, 1), (2, 2), (2, 1), (1, 2), (7, 1), (1, 7), (512, 512)]
EDGE = [-1.0, 1.0, -1.5, 1.5, -1e30, 1e30, 0.0, 1 - 2**-23, -1 + 2**-23, 1e-30, -3.0, 2.0]


def needs(backend: str) -> None:
    if backend == "native" and not native.available():
        pytest.skip("native kernel not buildable here")


def hard_coords(dtype: torch.dtype, n_random: int, seed: int) -> torch.Tensor:
    """Every pair of EDGE values (on the border, a float32 ulp inside, outside, huge) plus random points in
    [-1.2, 1.2]^2."""
    e = torch.tensor(EDGE, dtype=dtype)
    g = torch.Generator().manual_seed(seed)
    return torch.cat([torch.cartesian_prod(e, e), torch.rand(n_random, 2, generator=g, dtype=dtype) * 2.4 - 1.2])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
@pytest.mark.parametrize("hw", SIZES, ids=[f"{h}x{w}" for h, w in SIZES])
@pytest.mark.parametrize("backend", BACKENDS)
def test_extreme_plane_sizes_and_coordinates_match_grid_sample(backend, hw, dtype):
    """1x1 .. 512x512 planes at border / outside / huge coordinates match grid_sample, every backend.

    Values and plane gradients equal grid_sample's (align_corners, border), to 1e-12 (float64) or float32
    round-off scaled by the gradient's size (a 1 x 1 texel sums the cotangents of all ~450 points).
    """
    needs(backend)
    g = torch.Generator().manual_seed(hw[0] * 1000 + hw[1])
    plane = torch.randn(1, 3, *hw, generator=g, dtype=dtype, requires_grad=True)
    coords = hard_coords(dtype, 300, seed=hw[0])
    fast = sample_planes([plane], [coords], backend=backend)[0]
    ref = sample_plane_reference(plane, coords)
    assert bool(torch.isfinite(fast).all())
    tol = 1e-12 if dtype == torch.float64 else 2e-6
    torch.testing.assert_close(fast, ref, rtol=0, atol=tol * float(plane.detach().abs().max()))
    cot = torch.randn(ref.shape, generator=g, dtype=dtype)
    (g_fast,) = torch.autograd.grad(fast, plane, cot)
    (g_ref,) = torch.autograd.grad(ref, plane, cot)
    assert bool(torch.isfinite(g_fast).all())
    torch.testing.assert_close(g_fast, g_ref, rtol=0, atol=tol * max(1.0, float(g_ref.abs().max())))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("hw", [(2, 2), (512, 512), (5, 1), (1, 5)], ids=["2x2", "512x512", "5x1", "1x5"])
def test_border_and_outside_coordinates_hit_border_texels_exactly(backend, hw):
    """Coordinates at -1, 1 and beyond sample the border texels bit for bit, every backend.

    -1 and 1 are the centres of the first and last texels, and coordinates beyond them clamp to the border:
    the sampled value is the texel itself, bit for bit, with its whole gradient on that texel.
    """
    needs(backend)
    h, w = hw
    plane = torch.arange(float(h * w)).view(1, 1, h, w).requires_grad_()
    pts = [(-1.0, -1.0, 0, 0), (1.0, -1.0, 0, w - 1), (-1.0, 1.0, h - 1, 0), (1.0, 1.0, h - 1, w - 1),
           (1.5, -7.0, 0, w - 1), (-1e30, 1e30, h - 1, 0), (1e30, 1e30, h - 1, w - 1)]
    coords = torch.tensor([[x, y] for x, y, _, _ in pts])
    out = sample_planes([plane], [coords], backend=backend)[0, :, 0]
    assert out.tolist() == [float(r * w + c) for _, _, r, c in pts]
    for k, (_, _, r, c) in enumerate(pts):
        (g,) = torch.autograd.grad(out[k], plane, retain_graph=True)
        assert float(g[0, 0, r, c]) == 1.0 and float(g.sum()) == 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_stacked_planes_of_extreme_sizes_in_one_call(backend):
    """2x2, 512x512 and 7x1 planes sampled together in one stacked call match grid_sample.

    The field samples several planes in one call with stacked tables: a 2 x 2, a 512 x 512 and a 7 x 1 line
    side by side (row offsets 0, 4, 262148) read the right rows, in value and gradient.
    """
    needs(backend)
    g = torch.Generator().manual_seed(7)
    planes = [torch.randn(1, 2, *hw, generator=g, dtype=torch.float64, requires_grad=True)
              for hw in [(2, 2), (512, 512), (7, 1)]]
    points = hard_coords(torch.float64, 200, seed=3)
    points = torch.cat([points, points.flip(-1)], dim=-1)  # (P, 4): columns (x, y, y, x)
    axes = [(0, 1), (2, 3), (3, 0)]
    fast = sample_planes_at(planes, points, axes, backend=backend)
    ref = torch.stack([sample_plane_reference(p, points[:, list(a)]) for p, a in zip(planes, axes)])
    torch.testing.assert_close(fast, ref, rtol=0, atol=1e-12)
    cot = torch.randn(ref.shape, generator=g, dtype=torch.float64)
    for a, b in zip(torch.autograd.grad(fast, planes, cot), torch.autograd.grad(ref, planes, cot)):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_embedding_bag_coordinate_gradients_stay_finite_at_the_border():
    """embedding_bag coordinate gradients are finite on the border and zero where clamped.

    The pure-PyTorch path is differentiable in the coordinates too (through the bilinear weights): on the border,
    outside it and at 1e30 the coordinate gradient is finite, and zero wherever the sample is clamped.
    """
    plane = torch.randn(1, 2, 4, 5, dtype=torch.float64)
    coords = hard_coords(torch.float64, 0, seed=0).requires_grad_()
    out = sample_planes([plane], [coords], backend="embedding_bag")
    (g,) = torch.autograd.grad(out.sum(), coords)
    assert bool(torch.isfinite(g).all())
    clamped = coords.detach().abs() > 1
    assert float(g[clamped].abs().max()) == 0.0
