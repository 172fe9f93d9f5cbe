"""Oracle tests: our DTCWT against the ``dtcwt`` NumPy package (Kingsbury's algorithm, the reference).

Forward: lowpass and every highpass level equal ``dtcwt.Transform2d(biort, qshift).forward(X, nlevels=J)``.
Inverse: fed the reference's own coefficients, our inverse equals ``Transform2d.inverse``.
Tolerance: relative error = max |ours - ref| / max |ref|; <= 1e-10 in float64 (the brief asks 1e-6; we get ~1e-15)
and <= 1e-5 in float32. Every biort x qshift pair, J = 1..3, even and odd sizes.
"""

from __future__ import annotations

import logging
import zlib

import numpy as np
import pytest
import torch

from darenerf_plugin.wavelets import BIORT_NAMES, QSHIFT_NAMES, dtcwt_forward, dtcwt_inverse, highpass_shapes

dtcwt = pytest.importorskip("dtcwt")

# dtcwt calls the deprecated logging.warn for odd sizes.
pytestmark = pytest.mark.filterwarnings("ignore:The 'warn' function is deprecated:DeprecationWarning")

SIZES = [(64, 48), (63, 50), (66, 50), (32, 32), (17, 23)]
TOL = {torch.float64: 1e-10, torch.float32: 1e-5}


@pytest.fixture(autouse=True)
def _quiet_reference():
    # dtcwt logs a warning (through the deprecated logging.warn) for every odd-sized input.
    logging.disable(logging.WARNING)
    yield
    logging.disable(logging.NOTSET)


def rel_err(ours: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(ours - ref).max() / np.abs(ref).max())


def to_ours(hp: np.ndarray) -> np.ndarray:
    """Reference highpass (H', W', 6) complex -> our layout (6, H', W', 2)."""
    return np.stack((hp.real, hp.imag), axis=-1).transpose(2, 0, 1, 3)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("qshift", QSHIFT_NAMES)
@pytest.mark.parametrize("biort", BIORT_NAMES)
def test_matches_reference(biort: str, qshift: str, dtype: torch.dtype) -> None:
    rng = np.random.default_rng(zlib.crc32(f"{biort}/{qshift}/{dtype}".encode()))
    t = dtcwt.Transform2d(biort=biort, qshift=qshift)
    tol = TOL[dtype]
    for h, w in SIZES:
        for levels in (1, 2, 3):
            img = rng.standard_normal((h, w))
            if dtype == torch.float32:
                img = img.astype(np.float32).astype(np.float64)  # same input for both
            ref = t.forward(img, nlevels=levels)
            low, highs = dtcwt_forward(torch.from_numpy(img).to(dtype)[None, None], levels, biort, qshift)
            case = f"{h}x{w} J={levels}"
            assert low.dtype == dtype and len(highs) == levels
            assert tuple(low.shape[2:]) == ref.lowpass.shape, case
            assert rel_err(low[0, 0].double().numpy(), ref.lowpass) <= tol, case
            sizes = highpass_shapes(h, w, levels)
            assert sizes[-1] == ref.lowpass.shape, case
            for j, (ours, theirs) in enumerate(zip(highs, ref.highpasses)):
                assert tuple(ours.shape) == (1, 1, 6, *theirs.shape[:2], 2), case
                assert sizes[j] == theirs.shape[:2], case
                assert rel_err(ours[0, 0].double().numpy(), to_ours(theirs)) <= tol, f"{case} level {j + 1}"

            # Inverse on the reference's coefficients.
            x_ref = t.inverse(ref)
            lp = torch.from_numpy(ref.lowpass).to(dtype)[None, None]
            hps = [torch.from_numpy(to_ours(hp)).to(dtype)[None, None] for hp in ref.highpasses]
            x = dtcwt_inverse(lp, hps, biort, qshift)
            assert tuple(x.shape[2:]) == x_ref.shape == (h + h % 2, w + w % 2), case
            assert rel_err(x[0, 0].double().numpy(), x_ref) <= tol, f"{case} inverse"


def test_batched_matches_reference_per_image() -> None:
    """(N, C) batches: each plane is transformed independently (and the CPU chunking of planes is invisible)."""
    rng = np.random.default_rng(7)
    t = dtcwt.Transform2d(biort="near_sym_b", qshift="qshift_b")
    imgs = rng.standard_normal((2, 11, 20, 18))  # 22 planes: chunks of 8, 8, 6
    low, highs = dtcwt_forward(torch.from_numpy(imgs), 2, "near_sym_b", "qshift_b")
    back = dtcwt_inverse(low, highs, "near_sym_b", "qshift_b")
    for n in range(2):
        for c in range(11):
            ref = t.forward(imgs[n, c], nlevels=2)
            assert rel_err(low[n, c].numpy(), ref.lowpass) <= 1e-10
            for ours, theirs in zip(highs, ref.highpasses):
                assert rel_err(ours[n, c].numpy(), to_ours(theirs)) <= 1e-10
            assert rel_err(back[n, c].numpy(), t.inverse(ref)) <= 1e-10


@pytest.mark.parametrize("biort,qshift", [("near_sym_b", "qshift_d"), ("legall", "qshift_c")])
def test_images_smaller_than_the_filters_match_reference(biort: str, qshift: str) -> None:
    """Extensions longer than the image bounce (dtcwt.utils.reflect); 19-tap near_sym_b on a 1 x 1 image etc.

    Some of these bands are zero up to rounding (a 1 x 1 image is constant), so errors are taken relative to the
    input's magnitude rather than the band's.
    """
    rng = np.random.default_rng(3)
    t = dtcwt.Transform2d(biort=biort, qshift=qshift)
    for h, w in [(1, 1), (2, 3), (3, 2), (4, 6), (5, 9)]:
        for levels in (1, 2, 3):
            img = rng.standard_normal((h, w))
            scale = np.abs(img).max()
            ref = t.forward(img, nlevels=levels)
            low, highs = dtcwt_forward(torch.from_numpy(img)[None, None], levels, biort, qshift)
            assert np.abs(low[0, 0].numpy() - ref.lowpass).max() <= 1e-12 * scale
            for ours, theirs in zip(highs, ref.highpasses):
                assert np.abs(ours[0, 0].numpy() - to_ours(theirs)).max() <= 1e-12 * scale
            hps = [torch.from_numpy(to_ours(hp))[None, None] for hp in ref.highpasses]
            x = dtcwt_inverse(torch.from_numpy(ref.lowpass)[None, None], hps, biort, qshift)
            assert np.abs(x[0, 0].numpy() - t.inverse(ref)).max() <= 1e-12 * scale


@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")
def test_matches_pytorch_wavelets_layout() -> None:
    """Same tensor layout and values as pytorch_wavelets (o_dim=2, ri_dim=-1), forward and inverse."""
    ptw = pytest.importorskip("pytorch_wavelets")
    x = torch.randn(2, 3, 40, 36)
    for levels in (1, 2, 3):
        low, highs = dtcwt_forward(x, levels, "near_sym_b", "qshift_b")
        p_low, p_highs = ptw.DTCWTForward(biort="near_sym_b", qshift="qshift_b", J=levels)(x)
        assert torch.allclose(low, p_low, atol=1e-5)
        for a, b in zip(highs, p_highs):
            assert a.shape == b.shape and torch.allclose(a, b, atol=1e-5)
        p_back = ptw.DTCWTInverse(biort="near_sym_b", qshift="qshift_b")((low, highs))
        assert torch.allclose(dtcwt_inverse(low, highs, "near_sym_b", "qshift_b"), p_back, atol=1e-5)
