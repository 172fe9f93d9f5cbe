"""The compiled CPU level-1 DTCWT (kernels/dtcwt_cpu.cpp) equals its PyTorch reference twin in value and
gradient, for every level-1 filter, in float32 and float64."""

import pytest
import torch

from darenerf_plugin.kernels import native
from darenerf_plugin.wavelets import BIORT_NAMES, dtcwt_forward, dtcwt_inverse, lowlevel

pytestmark = pytest.mark.skipif(not native.available(), reason="native kernels cannot be built here")


def _run(use_native: bool, x: torch.Tensor, biort: str):
    old = lowlevel.USE_NATIVE
    lowlevel.USE_NATIVE = use_native
    try:
        xx = x.clone().requires_grad_(True)
        lo, hs = dtcwt_forward(xx, levels=1, biort=biort)
        g = torch.Generator().manual_seed(1)
        cl, ch = torch.randn(lo.shape, generator=g, dtype=x.dtype), torch.randn(hs[0].shape, generator=g, dtype=x.dtype)
        (gx,) = torch.autograd.grad((lo * cl).sum() + (hs[0] * ch).sum(), xx)
        lo2 = lo.detach().clone().requires_grad_(True)
        hi2 = hs[0].detach().clone().requires_grad_(True)
        y = dtcwt_inverse(lo2, [hi2], biort=biort)
        glo, ghi = torch.autograd.grad((y * x).sum(), (lo2, hi2))
        return lo.detach(), hs[0].detach(), gx, y.detach(), glo, ghi
    finally:
        lowlevel.USE_NATIVE = old


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-12), (torch.float32, 2e-5)])
@pytest.mark.parametrize("biort", BIORT_NAMES)
# widths below one vector, between one and the four-vector block, exactly one block and blocks with a tail
@pytest.mark.parametrize("shape", [(1, 3, 16, 12), (2, 2, 6, 10), (1, 1, 2, 2), (1, 4, 34, 18), (1, 2, 8, 32),
                                   (1, 2, 20, 70), (2, 1, 4, 46)])
def test_native_equals_reference(shape, biort, dtype, tol):
    x = torch.randn(*shape, generator=torch.Generator().manual_seed(0), dtype=dtype)
    for a, b in zip(_run(True, x, biort), _run(False, x, biort)):
        torch.testing.assert_close(a, b, atol=tol * max(1.0, float(b.abs().max())), rtol=0)
