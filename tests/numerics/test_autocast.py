"""The hard forward cases of test_model_extremes.py under autocast (float16 / bfloat16): finite colour, accumulation
and gradients, rendering kept in float32, close to the float32 forward.

The CUDA cases carry the one marker ``requires_cuda`` and skip without a GPU; the same cases also run under CPU
autocast, which is how the masked_scatter dtype bug (below) was found on a machine without one.
"""

from __future__ import annotations

import pytest
import torch

from tests.conftest import requires_cuda

KINDS = {
    "dense-static": dict(planes="dense"),
    "dare-static": dict(planes="dare"),
    "dare-dynamic": dict(planes="dare", dynamic=True),
}
RAY_CASES = ["axis_aligned", "axis_aligned_negative_zero", "tangent_to_face", "along_edge", "inside", "miss",
             "through_edge_point", "through_corner"]
DENSITY_CASES = {"density_1e6": 1e6, "density_0": -1e4}
CASES = RAY_CASES + list(DENSITY_CASES)
# colour / accumulation tolerance against the float32 forward: the MLP and the density basis run in the low
# precision; measured on CPU at most 1e-4 (float16) and 1.1e-3 (bfloat16), so these leave a 10x margin
TOL = {torch.float16: 2e-3, torch.bfloat16: 1e-2}
DTYPES = pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16], ids=["f16", "bf16"])


def run_case(device, dtype, kind, case, make_model, batch_of, hard_rays, finite, grads_of):
    shift = DENSITY_CASES.get(case, 0.0)
    dynamic = KINDS[kind].get("dynamic", False)
    model = make_model(density_shift=shift, **KINDS[kind]).to(device)
    name = case if case in RAY_CASES else "axis_aligned"
    o, d = (t.float() for t in hard_rays[name])
    batch = batch_of(o, d, dynamic=dynamic).to(device)
    ref = model(batch, jitter=False)
    with torch.autocast(device_type=device, dtype=dtype):
        out = model(batch, jitter=False)
    rgb, acc = out["rgb"].detach(), out["accumulation"].detach()
    assert rgb.dtype == torch.float32 and acc.dtype == torch.float32  # the renderer stays in float32
    assert finite([rgb, acc, out["depth"].detach()])
    assert float(acc.min()) >= 0.0 and float(acc.max()) <= 1.0 + 1e-6
    torch.testing.assert_close(rgb, ref["rgb"].detach(), rtol=0, atol=TOL[dtype])
    torch.testing.assert_close(acc, ref["accumulation"].detach(), rtol=0, atol=TOL[dtype])
    if name in ("miss", "through_edge_point", "through_corner") or case == "density_0":
        assert torch.equal(rgb, batch.background)
    if case == "density_1e6":
        assert acc.tolist() == [1.0] * len(o)
    assert finite(grads_of(model, out["rgb"].sum() + out["accumulation"].sum()))


@DTYPES
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("kind", list(KINDS))
def test_cpu_autocast_forward(make_model, batch_of, hard_rays, finite, grads_of, kind, case, dtype):
    """Each hard forward case under CPU autocast: finite float32 outputs near the float32 forward.

    CPU autocast: each hard forward case renders finite float32 outputs close to the float32 forward.
    """
    run_case("cpu", dtype, kind, case, make_model, batch_of, hard_rays, finite, grads_of)


@requires_cuda
@DTYPES
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("kind", list(KINDS))
def test_cuda_autocast_forward(make_model, batch_of, hard_rays, finite, grads_of, kind, case, dtype):
    """Each hard forward case under CUDA autocast: finite float32 outputs near the float32 forward.

    CUDA autocast (embedding_bag sampling, cuDNN DTCWT): each hard forward case renders finite float32 outputs
    close to the float32 CUDA forward, with finite gradients.
    """
    run_case("cuda", dtype, kind, case, make_model, batch_of, hard_rays, finite, grads_of)


def run_overflow(device, make_wall_model, batch_of, wall_rays, finite, grads_of):
    # features 4e4 fit float16 (max 65504), their two-channel sum 8e4 does not: the density is inf
    model = make_wall_model(0.05, 4e4).to(device)
    o, d = wall_rays
    batch = batch_of(o, d).to(device)
    ref = model(batch, jitter=False)
    with torch.autocast(device_type=device, dtype=torch.float16):
        state = model.field.prepare()
        assert torch.isinf(model.field.density(state, torch.tensor([[0.9, 0.1, 0.2]], device=device), None)).all()
        out = model(batch, jitter=False)
    assert finite([out["rgb"].detach(), out["accumulation"].detach()])
    torch.testing.assert_close(out["accumulation"].detach(), torch.ones(len(o), device=device), rtol=0, atol=1e-6)
    torch.testing.assert_close(out["rgb"].detach(), ref["rgb"].detach(), rtol=0, atol=TOL[torch.float16])
    assert finite(grads_of(model, out["rgb"].sum()))


def test_cpu_autocast_density_overflowing_float16_stays_finite(make_wall_model, batch_of, wall_rays, finite,
                                                               grads_of):
    """A density overflowing float16 to inf under CPU autocast renders an opaque wall, finite.

    A density above float16's 65504 becomes inf under autocast: the wall is opaque (accumulation 1 to 1e-6), the
    colour finite and close to float32's, the gradients finite.

    Regression: the exclusive sum cumsum(tau) - tau was inf - inf = NaN there, so the colour and the loss were
    NaN (the trainer skips such steps until it gives up: the long-run NaN death).
    """
    run_overflow("cpu", make_wall_model, batch_of, wall_rays, finite, grads_of)


@requires_cuda
def test_cuda_autocast_density_overflowing_float16_stays_finite(make_wall_model, batch_of, wall_rays, finite,
                                                                grads_of):
    """A density overflowing float16 to inf under CUDA autocast renders an opaque wall, finite.

    The CUDA twin of the float16 density-overflow case.
    """
    run_overflow("cuda", make_wall_model, batch_of, wall_rays, finite, grads_of)


@requires_cuda
@DTYPES
def test_cuda_autocast_renderer_and_transform_at_extremes(dtype):
    """CUDA autocast leaves extreme-density weights and the 1e30-scale DTCWT exactly as in float32.

    Under CUDA autocast the renderer keeps densities of 1e6 / 0 exact (opaque first sample, zero weight) and the
    DTCWT at 1e30 scale returns exactly its float32 result without autocast (autocast is disabled inside it), which
    reconstructs the input (tolerance allows cuDNN's TF32 convolutions).
    """
    from darenerf_plugin.kernels.volume import render_weights
    from darenerf_plugin.wavelets import dtcwt_forward, dtcwt_inverse

    sigma = torch.tensor([[1e6, 1e6, 0.0], [0.0, 0.0, 0.0]], device="cuda")
    deltas = torch.full((2, 3), 0.1, device="cuda")
    x = torch.randn(1, 2, 13, 10, device="cuda") * 1e30
    y_plain = dtcwt_inverse(*dtcwt_forward(x, 2))
    with torch.autocast(device_type="cuda", dtype=dtype):
        w, _ = render_weights(sigma, deltas)
        low, highs = dtcwt_forward(x, 2)
        y = dtcwt_inverse(low, highs)
    assert w.tolist() == [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    assert y.dtype == torch.float32 and bool(torch.isfinite(y).all()) and torch.equal(y, y_plain)
    assert float((y[..., :13, :10] - x).abs().max() / x.abs().max()) <= 5e-3
