"""The embedding_bag fast path of bilinear plane sampling equals grid_sample in value and gradient."""

import pytest
import torch

from darenerf_plugin.kernels import native
from darenerf_plugin.kernels.plane_sampling import sample_plane_reference, sample_planes


@pytest.mark.parametrize("backend", ["embedding_bag", "native"])
@pytest.mark.parametrize("hw", [(7, 9), (16, 16), (5, 1), (1, 6), (2, 2)])
def test_fast_path_matches_grid_sample(hw, backend):
    if backend == "native" and not native.available():
        pytest.skip("native kernel not buildable here")
    g = torch.Generator().manual_seed(0)
    planes = [torch.randn(1, 5, *hw, generator=g, dtype=torch.float64, requires_grad=True) for _ in range(3)]
    coords = [torch.rand(200, 2, generator=g, dtype=torch.float64) * 2.4 - 1.2 for _ in range(3)]  # some outside
    coords[0][:4] = torch.tensor([[-1.0, -1.0], [1.0, 1.0], [1.0, -1.0], [0.0, 0.0]], dtype=torch.float64)
    fast = sample_planes(planes, coords, backend=backend)
    ref = torch.stack([sample_plane_reference(p, c) for p, c in zip(planes, coords)])
    torch.testing.assert_close(fast, ref, atol=1e-12, rtol=0)
    cot = torch.randn(ref.shape, generator=g, dtype=torch.float64)
    g_fast = torch.autograd.grad(fast, planes, cot)
    g_ref = torch.autograd.grad(ref, planes, cot)
    for a, b in zip(g_fast, g_ref):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


def test_corner_texels_are_hit_exactly():
    plane = torch.arange(12.0).view(1, 1, 3, 4)
    coords = [torch.tensor([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])]
    out = sample_planes([plane], coords)[0, :, 0]
    assert out.tolist() == [0.0, 3.0, 8.0, 11.0]


def test_native_backward_is_identical_for_any_thread_count():
    if not native.available():
        pytest.skip("native kernel not buildable here")
    g = torch.Generator().manual_seed(1)
    plane = torch.randn(1, 8, 33, 17, generator=g, requires_grad=True)
    coords = [torch.rand(5000, 2, generator=g) * 2 - 1]
    cot = torch.randn(1, 5000, 8, generator=g)
    grads = []
    old = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            grads.append(torch.autograd.grad(sample_planes([plane], coords, backend="native"), plane, cot)[0])
    finally:
        torch.set_num_threads(old)
    assert torch.equal(grads[0], grads[1])


@pytest.mark.parametrize("backend", ["embedding_bag", "native"])
def test_fused_pairs_equal_the_product_of_samples(backend):
    from darenerf_plugin.kernels.plane_sampling import sample_plane_pairs

    if backend == "native" and not native.available():
        pytest.skip("native kernel not buildable here")
    g = torch.Generator().manual_seed(2)
    a = [torch.randn(1, 6, 9, 7, generator=g, dtype=torch.float64, requires_grad=True) for _ in range(3)]
    b = [torch.randn(1, 6, 8, w, generator=g, dtype=torch.float64, requires_grad=True) for w in (5, 1, 3)]
    pts = torch.rand(300, 4, generator=g, dtype=torch.float64) * 2.2 - 1.1
    axes_a, axes_b = [(0, 1), (0, 2), (1, 2)], [(3, 2), (3, 1), (3, 0)]
    out = sample_plane_pairs(a, b, pts, axes_a, axes_b, backend=backend)
    ref = torch.stack([sample_plane_reference(p, pts[:, list(ax)]) * sample_plane_reference(q, pts[:, list(bx)])
                       for p, q, ax, bx in zip(a, b, axes_a, axes_b)])
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)
    cot = torch.randn(ref.shape, generator=g, dtype=torch.float64)
    for x, y in zip(torch.autograd.grad(out, a + b, cot), torch.autograd.grad(ref, a + b, cot)):
        torch.testing.assert_close(x, y, atol=1e-12, rtol=0)


@pytest.mark.parametrize("pairs", [False, True])
def test_nan_coordinates_give_nan_features_equal_to_the_reference_twin(pairs):
    """A NaN coordinate has a defined result in both backends: NaN features for that point (and NaN gradient on
    the texels it reads), never a read outside the table; every other point is unaffected."""
    from darenerf_plugin.kernels.plane_sampling import sample_plane_pairs, sample_planes_at

    if not native.available():
        pytest.skip("native kernel not buildable here")
    g = torch.Generator().manual_seed(3)
    planes = [torch.randn(1, 4, h, w, generator=g, dtype=torch.float64, requires_grad=True)
              for h, w in ((6, 5), (3, 7), (4, 1), (5, 2))]
    pts = torch.rand(64, 4, generator=g, dtype=torch.float64) * 2 - 1
    nan = float("nan")
    pts[3, 0] = pts[10, 1] = pts[20, 3] = nan
    pts[30, :] = nan
    pts[40, 0], pts[41, 1] = float("inf"), -float("inf")  # infinities clamp to the border, as grid_sample
    axes_a, axes_b = [(0, 1), (1, 2)], [(3, 2), (3, 0)]

    def run(backend):
        if pairs:
            return sample_plane_pairs(planes[:2], planes[2:], pts, axes_a, axes_b, backend=backend)
        return sample_planes_at(planes, pts, axes_a + axes_b, backend=backend)

    out = {b: run(b) for b in ("native", "embedding_bag")}
    torch.testing.assert_close(out["native"], out["embedding_bag"], atol=1e-12, rtol=0, equal_nan=True)
    for k, (a, b) in enumerate(axes_a + axes_b) if not pairs else []:
        bad = torch.isnan(pts[:, a]) | torch.isnan(pts[:, b])
        assert bool(torch.isnan(out["native"][k][bad]).all()) and not bool(torch.isnan(out["native"][k][~bad]).any())
        ref = sample_plane_reference(planes[k], pts[~bad][:, [a, b]])
        torch.testing.assert_close(out["native"][k][~bad], ref, atol=1e-12, rtol=0)
    cot = torch.randn(out["native"].shape, generator=g, dtype=torch.float64)
    grads = {b: torch.autograd.grad(v, planes, cot) for b, v in out.items()}
    for x, y in zip(grads["native"], grads["embedding_bag"]):
        torch.testing.assert_close(x, y, atol=1e-12, rtol=0, equal_nan=True)
    assert any(bool(torch.isnan(x).any()) for x in grads["native"])  # the NaN reached the texels it read


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_forward_only_pairs_are_bit_identical_to_the_autograd_forward(dtype):
    """Without gradients the native backend runs its forward-only kernel (nothing kept for a backward); its
    products equal the autograd path's bit for bit, NaN coordinates included, with or without a prebuilt table."""
    from darenerf_plugin.kernels.plane_sampling import pair_table, sample_plane_pairs

    if not native.available():
        pytest.skip("native kernel not buildable here")
    g = torch.Generator().manual_seed(4)
    a = [torch.randn(1, 24, h, w, generator=g, dtype=dtype) for h, w in ((33, 17), (9, 40), (16, 16))]
    b = [torch.randn(1, 24, h, w, generator=g, dtype=dtype) for h, w in ((33, 7), (9, 1), (16, 3))]
    pts = torch.rand(5000, 4, generator=g, dtype=dtype) * 2.2 - 1.1
    pts[7, 2] = pts[99, :] = float("nan")
    axes_a, axes_b = [(0, 1), (0, 2), (1, 2)], [(3, 2), (3, 1), (3, 0)]
    with_grad = sample_plane_pairs([p.requires_grad_() for p in a], [q.requires_grad_() for q in b], pts, axes_a,
                                   axes_b, backend="native")
    assert with_grad.grad_fn is not None
    with torch.no_grad():
        table = pair_table(a, b)
        plain = sample_plane_pairs(a, b, pts, axes_a, axes_b, backend="native")
        cached = sample_plane_pairs(a, b, pts, axes_a, axes_b, backend="native", table=table)
        cached_eb = sample_plane_pairs(a, b, pts, axes_a, axes_b, backend="embedding_bag", table=table)
    assert plain.grad_fn is None
    for out in (plain, cached):
        assert torch.equal(out.isnan(), with_grad.isnan())
        assert torch.equal(out.nan_to_num(), with_grad.detach().nan_to_num())
    torch.testing.assert_close(cached_eb, plain, equal_nan=True)


def test_a_pair_table_for_other_planes_is_refused():
    from darenerf_plugin.kernels.plane_sampling import pair_table, sample_plane_pairs

    a = [torch.randn(1, 4, 5, 5) for _ in range(2)]
    b = [torch.randn(1, 4, 5, 3) for _ in range(2)]
    with pytest.raises(ValueError, match="the pair table holds 2 pairs, got 3 and 3 planes"):
        sample_plane_pairs(a + a[:1], b + b[:1], torch.zeros(3, 4), [(0, 1)] * 3, [(3, 2)] * 3,
                           table=pair_table(a, b))
