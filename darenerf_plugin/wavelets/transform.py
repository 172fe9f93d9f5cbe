"""Forward and inverse 2-D dual-tree complex wavelet transform (DTCWT) as pure, differentiable functions.

Algorithm: Kingsbury's 2-D DTCWT exactly as the ``dtcwt`` NumPy package computes it (``dtcwt.numpy.Transform2d``):
level 1 filters undecimated with a biorthogonal pair and q2c-packs each highpass band into two complex subbands;
levels >= 2 use the quarter-shift pair with decimation and interleaved trees. Results match the reference to float64 rounding (tests/wavelets/test_dtcwt_oracle.py).

Layout (pytorch_wavelets' ``o_dim=2, ri_dim=-1``): a highpass level is (N, C, 6, H', W', 2) with the orientations
in the reference order (15, 45, 75, 105, 135, 165 degrees) and the last axis (real, imaginary).

Dtypes: float32 and float64 are computed natively. float16 and bfloat16 inputs are computed in float32 and the
results cast back to the input dtype (so their error is the output dtype's rounding, not an accumulated
half-precision one); autocast is disabled inside the transform for the same reason. Other dtypes raise ValueError.

Autograd: the transform is linear. Level 1 (the DaReNeRF hot path) runs as two ``torch.autograd.Function``s that
are each other's backward (analysis and synthesis with the same filters are exact adjoints for the symmetric biort
filters, see :func:`.lowlevel.level1_kernels`); they save no activations. Levels >= 2 use autograd through conv
and indexing ops. Double backward works for both.
"""

from __future__ import annotations

import contextlib
import functools
import operator
from collections.abc import Sequence

import torch
from torch import Tensor

from darenerf_plugin.wavelets import lowlevel as ll_
from darenerf_plugin.wavelets.filters import (
    DEFAULT_BIORT,
    DEFAULT_QSHIFT,
    Biort,
    QShift,
    check_biort,
    check_qshift,
    get_biort,
    get_qshift,
)

__all__ = ["dtcwt_forward", "dtcwt_inverse", "highpass_shapes"]

_NATIVE = (torch.float32, torch.float64)
_UPCAST = (torch.float16, torch.bfloat16)


# ---------------------------------------------------------------------------------------------------------------
# Cached kernels (keyed by name, dtype, device; never stored in a module, so never in a state_dict)
# ---------------------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def _level1(name: str, dtype: torch.dtype, device: torch.device) -> tuple[ll_.Level1Kernels, ll_.Level1Kernels]:
    """(analysis kernels from h0o/h1o, synthesis kernels from g0o/g1o), built in float64 then cast."""
    f = get_biort(name, torch.float64, device)

    def cast(k: ll_.Level1Kernels) -> ll_.Level1Kernels:
        return ll_.Level1Kernels(two=k.two.to(dtype), four=k.four.to(dtype), pad=k.pad)

    return cast(ll_.level1_kernels(f.h0o, f.h1o)), cast(ll_.level1_kernels(f.g0o, f.g1o))


@functools.lru_cache(maxsize=None)
def _qshift(name: str, dtype: torch.dtype, device: torch.device) -> ll_.QShiftKernels:
    f = get_qshift(name, torch.float64, device)
    k = ll_.qshift_kernels(f.h0a, f.h0b, f.h1a, f.h1b, f.g0a, f.g0b, f.g1a, f.g1b)
    return k._replace(dec=k.dec.to(dtype), inter=k.inter.to(dtype))


# ---------------------------------------------------------------------------------------------------------------
# Level-1 autograd Functions: each one's backward is the other (adjoints for symmetric filters); nothing saved
# ---------------------------------------------------------------------------------------------------------------


class _Level1Analysis(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: Tensor, kernels: ll_.Level1Kernels) -> tuple[Tensor, Tensor]:  # type: ignore[override]
        ctx.kernels = kernels
        return ll_.level1_analysis(x, kernels)

    @staticmethod
    def backward(ctx, g_ll: Tensor, g_yh: Tensor):  # type: ignore[override]
        return _Level1Synthesis.apply(g_ll, g_yh, ctx.kernels), None


class _Level1Synthesis(torch.autograd.Function):
    @staticmethod
    def forward(ctx, lowpass: Tensor, yh: Tensor, kernels: ll_.Level1Kernels) -> Tensor:  # type: ignore[override]
        ctx.kernels = kernels
        return ll_.level1_synthesis(lowpass, yh, kernels)

    @staticmethod
    def backward(ctx, g_x: Tensor):  # type: ignore[override]
        g_ll, g_yh = _Level1Analysis.apply(g_x, ctx.kernels)
        return g_ll, g_yh, None


# ---------------------------------------------------------------------------------------------------------------
# Levels >= 2 (plain differentiable ops)
# ---------------------------------------------------------------------------------------------------------------


def _level_j_forward(low: Tensor, k: ll_.QShiftKernels) -> tuple[Tensor, Tensor]:
    """One q-shift level: (B, H, W) lowpass -> next lowpass (B, H'/2, W'/2), highpass (B, 6, H'/4, W'/4, 2)."""
    n = ll_.chunk_planes(low.shape[0], 8 * low.shape[-2] * low.shape[-1] * low.element_size(), low.device)
    if n < low.shape[0]:  # CPU: bounded working set (see lowlevel.CPU_CHUNK_BYTES); autograd sees slices + cat
        parts = [_level_j_forward_one(c, k) for c in low.split(n)]
        return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])
    return _level_j_forward_one(low, k)


def _level_j_forward_one(low: Tensor, k: ll_.QShiftKernels) -> tuple[Tensor, Tensor]:
    # Reference: a lowpass whose rows (cols) are not a multiple of 4 gets one symmetric sample at both ends.
    if low.shape[-2] % 4:
        low = ll_.sym_pad(low, -2, 1, 1)
    if low.shape[-1] % 4:
        low = ll_.sym_pad(low, -1, 1, 1)
    b, h, w = low.shape
    a = ll_.qshift_decimate(low.unsqueeze(1), k, -2).view(b, 2, h // 2, w)  # [lo, hi] along H
    q = ll_.qshift_decimate(a, k, -1)  # (B, 2 [H lo/hi], 2 [W lo/hi], H/2, W/2)
    bands = torch.stack((q[:, 1, 0], q[:, 0, 1], q[:, 1, 1]), dim=1)  # lh, hl, hh
    return q[:, 0, 0], ll_.q2c(bands)


def _level_j_inverse(low: Tensor, yh: Tensor, k: ll_.QShiftKernels) -> Tensor:
    """Inverse of one q-shift level: (B, H, W) lowpass + (B, 6, H/2, W/2, 2) -> (B, 2H, 2W)."""
    n = ll_.chunk_planes(low.shape[0], 16 * low.shape[-2] * low.shape[-1] * low.element_size(), low.device)
    if n < low.shape[0]:
        return torch.cat([_level_j_inverse_one(a, b, k) for a, b in zip(low.split(n), yh.split(n))])
    return _level_j_inverse_one(low, yh, k)


def _level_j_inverse_one(low: Tensor, yh: Tensor, k: ll_.QShiftKernels) -> Tensor:
    b, h, w = low.shape
    bands = ll_.c2q(yh)  # lh, hl, hh
    pairs = torch.cat((low.unsqueeze(1), bands), dim=1).view(b, 2, 2, h, w)  # (low, lh), (hl, hh)
    y = ll_.qshift_interpolate(pairs, k, -2)  # (B, 2, 2H, W): lowpass-along-W branch, highpass branch
    return ll_.qshift_interpolate(y.unsqueeze(1), k, -1)[:, 0]


# ---------------------------------------------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------------------------------------------


def _work_dtype(t: Tensor, what: str) -> torch.dtype:
    if t.dtype in _NATIVE:
        return t.dtype
    if t.dtype in _UPCAST:
        return torch.float32
    raise ValueError(
        f"{what} must be float16, bfloat16, float32 or float64, got dtype {t.dtype} (shape {tuple(t.shape)})"
    )


def _check_levels(levels: int) -> int:
    if isinstance(levels, bool):
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}")
    try:
        j = operator.index(levels)
    except TypeError:
        raise ValueError(f"levels must be an integer >= 1, got {levels!r}") from None
    if j < 1:
        raise ValueError(f"levels must be >= 1, got {j}")
    return j


def _no_autocast(device: torch.device) -> contextlib.AbstractContextManager:
    # Autocast would run our convs in half precision again; the transform keeps its own dtype policy.
    try:
        on = torch.is_autocast_enabled(device.type)
    except (TypeError, RuntimeError):  # device types that autocast does not know
        on = False
    return torch.autocast(device_type=device.type, enabled=False) if on else contextlib.nullcontext()


def highpass_shapes(height: int, width: int, levels: int = 1) -> list[tuple[int, int]]:
    """Spatial sizes (H', W') of each highpass level for an (H, W) input, and the lowpass size last.

    Args:
        height, width: input size (odd sizes allowed; they are extended by one row / column first).
        levels: number of levels J >= 1.

    Returns:
        J + 1 pairs: the highpass sizes of levels 1..J, then the final lowpass size.

    >>> highpass_shapes(63, 50, 2)
    [(32, 25), (16, 13), (32, 26)]
    """
    j = _check_levels(levels)
    if height < 1 or width < 1:
        raise ValueError(f"image size must be positive, got {(height, width)}")
    h, w = height + height % 2, width + width % 2
    sizes = [(h // 2, w // 2)]
    for _ in range(1, j):
        h, w = h + (h % 4 and 2), w + (w % 4 and 2)
        h, w = h // 2, w // 2
        sizes.append((h // 2, w // 2))
    sizes.append((h, w))
    return sizes


# ---------------------------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------------------------


def dtcwt_forward(
    x: Tensor, levels: int = 1, biort: Biort = DEFAULT_BIORT, qshift: QShift = DEFAULT_QSHIFT
) -> tuple[Tensor, list[Tensor]]:
    """Forward 2-D DTCWT of a batch of images (differentiable).

    Args:
        x: (N, C, H, W) real images. Odd H (W) is first extended by duplicating the last row (column), as the
            reference does, so the transform describes an (H + H % 2, W + W % 2) image.
        levels: number of levels J >= 1.
        biort: level-1 biorthogonal filters (:data:`.filters.Biort`).
        qshift: level>=2 q-shift filters (:data:`.filters.QShift`); unused when ``levels == 1``.

    Returns:
        ``(lowpass, highpasses)``. J = 1: lowpass (N, C, H, W) at full resolution and one highpass
        (N, C, 6, H/2, W/2, 2). Level j >= 2 halves the previous lowpass (after padding it to a multiple of 4 by
        one symmetric sample per side where needed): lowpass (N, C, H / 2^(J-1), W / 2^(J-1)) for sizes divisible
        by 2^J. See :func:`highpass_shapes`. Orientations (axis 2) are 15, 45, 75, 105, 135, 165 degrees; the last
        axis is (real, imaginary). Outputs have the dtype of ``x`` (float16 / bfloat16 are computed in float32).
        As in the reference, the level-1 lowpass has DC gain 1 and each further level multiplies it by 2 (the
        q-shift lowpass filters sum to sqrt(2)).

    Raises:
        ValueError: ``x`` not 4-D, empty, or not a supported floating dtype; ``levels < 1``; an unknown filter name.

    >>> x = torch.randn(2, 3, 64, 48)
    >>> lowpass, highpasses = dtcwt_forward(x, levels=2)
    >>> tuple(lowpass.shape), [tuple(h.shape) for h in highpasses]
    ((2, 3, 32, 24), [(2, 3, 6, 32, 24, 2), (2, 3, 6, 16, 12, 2)])
    """
    check_biort(biort)
    check_qshift(qshift)
    j = _check_levels(levels)
    if not isinstance(x, Tensor):
        raise ValueError(f"x must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 4:
        raise ValueError(f"x must be (N, C, H, W), got shape {tuple(x.shape)}")
    if x.numel() == 0:
        raise ValueError(f"x must be non-empty, got shape {tuple(x.shape)}")
    work = _work_dtype(x, "x")
    n, c, h, w = x.shape
    with _no_autocast(x.device):
        img = x.reshape(n * c, h, w).to(work)
        if h % 2:  # reference: duplicate the bottom row, then the rightmost column
            img = torch.cat((img, img[:, -1:]), dim=1)
        if w % 2:
            img = torch.cat((img, img[:, :, -1:]), dim=2)
        analysis, _ = _level1(biort, work, x.device)
        low, yh = _Level1Analysis.apply(img, analysis)
        highs = [yh]
        if j > 1:
            qk = _qshift(qshift, work, x.device)
            for _ in range(1, j):
                low, yh = _level_j_forward(low, qk)
                highs.append(yh)
    low = low.reshape(n, c, *low.shape[-2:]).to(x.dtype)
    return low, [y.reshape(n, c, *y.shape[1:]).to(x.dtype) for y in highs]


def dtcwt_inverse(
    lowpass: Tensor,
    highpasses: Sequence[Tensor | None],
    biort: Biort = DEFAULT_BIORT,
    qshift: QShift = DEFAULT_QSHIFT,
) -> Tensor:
    """Inverse 2-D DTCWT (differentiable); J = ``len(highpasses)``.

    Args:
        lowpass: (N, C, H_J, W_J), the coarsest lowpass as returned by :func:`dtcwt_forward`.
        highpasses: J tensors (N, C, 6, H_j, W_j, 2), finest first. Sizes must chain as the forward transform
            produces them: the lowpass is twice the coarsest band, and each reconstructed level is twice the next
            finer band or two samples larger (the forward padding to a multiple of 4, cropped here as in the
            reference). An entry may be None, meaning all zeros of the size the level above implies; a None band
            carries no size, so nothing is cropped to fit it.
        biort: level-1 filters; must match the forward transform.
        qshift: level>=2 filters; unused when J == 1.

    Returns:
        (N, C, 2 * H_1, 2 * W_1) where (H_1, W_1) is the finest band's size: an odd-sized input of
        :func:`dtcwt_forward` comes back one row / column larger (crop it yourself, as with the reference).
        Same dtype as ``lowpass``.

    Raises:
        ValueError: bad ndim, dtype or device; an empty ``highpasses``; shapes that do not chain (the message quotes
            the offending shapes); an unknown filter name.

    >>> lowpass, highpasses = dtcwt_forward(torch.randn(1, 4, 32, 32))
    >>> y = dtcwt_inverse(lowpass, highpasses)
    >>> tuple(y.shape)
    (1, 4, 32, 32)
    """
    check_biort(biort)
    check_qshift(qshift)
    if not isinstance(lowpass, Tensor):
        raise ValueError(f"lowpass must be a torch.Tensor, got {type(lowpass).__name__}")
    if lowpass.ndim != 4:
        raise ValueError(f"lowpass must be (N, C, H, W), got shape {tuple(lowpass.shape)}")
    if lowpass.numel() == 0:
        raise ValueError(f"lowpass must be non-empty, got shape {tuple(lowpass.shape)}")
    work = _work_dtype(lowpass, "lowpass")
    if isinstance(highpasses, Tensor) or not isinstance(highpasses, Sequence):
        raise ValueError(
            "highpasses must be a list of tensors (one per level), got "
            + (f"a tensor of shape {tuple(highpasses.shape)}" if isinstance(highpasses, Tensor)
               else type(highpasses).__name__)
        )
    if len(highpasses) == 0:
        raise ValueError("highpasses is empty: the inverse needs at least one level")
    n, c, hl, wl = lowpass.shape
    lp = tuple(lowpass.shape)
    for i, y in enumerate(highpasses):
        if y is None:
            continue
        if not isinstance(y, Tensor):
            raise ValueError(f"highpasses[{i}] must be a tensor or None, got {type(y).__name__}")
        s = tuple(y.shape)
        if y.ndim != 6 or s[2] != 6 or s[5] != 2 or s[:2] != (n, c):
            raise ValueError(
                f"highpasses[{i}] must be (N, C, 6, H', W', 2) with (N, C) = {(n, c)} of lowpass {lp}, got {s}"
            )
        if y.dtype != lowpass.dtype:
            raise ValueError(f"highpasses[{i}] has dtype {y.dtype} but lowpass has {lowpass.dtype}")
        if y.device != lowpass.device:
            raise ValueError(f"highpasses[{i}] is on {y.device} but lowpass is on {lowpass.device}")

    # Walk the sizes from the coarsest level down, exactly as the reconstruction will, before computing anything.
    sizes = _band_sizes(lowpass, highpasses)
    crops: list[tuple[bool, bool]] = []
    cur = (hl, wl)
    for i in range(len(highpasses) - 1, 0, -1):
        cur = (2 * cur[0], 2 * cur[1])
        tgt = sizes[i - 1]
        crop = []
        for axis in (0, 1):
            if tgt is None or cur[axis] == 2 * tgt[axis]:
                crop.append(False)
            elif cur[axis] == 2 * tgt[axis] + 2:
                crop.append(True)
            else:
                raise ValueError(
                    f"highpasses[{i - 1}] of shape {tuple(highpasses[i - 1].shape)} does not fit the level-{i + 1}"
                    f" reconstruction of size {cur} (expected bands of {(cur[0] // 2, cur[1] // 2)}, or one"
                    f" sample smaller per side); lowpass {lp}"
                )
        crops.append((crop[0], crop[1]))
        cur = (cur[0] - 2 * crop[0], cur[1] - 2 * crop[1])

    dev = lowpass.device
    bsz = n * c
    with _no_autocast(dev):
        z = lowpass.reshape(bsz, hl, wl).to(work)

        def band(i: int, h: int, w: int) -> Tensor:
            y = highpasses[i]
            if y is None:
                return z.new_zeros(bsz, 6, h, w, 2)
            return y.reshape(bsz, 6, h, w, 2).to(work)

        if len(highpasses) > 1:
            qk = _qshift(qshift, work, dev)
            for step, i in enumerate(range(len(highpasses) - 1, 0, -1)):
                z = _level_j_inverse(z, band(i, z.shape[-2] // 2, z.shape[-1] // 2), qk)
                crop_h, crop_w = crops[step]
                if crop_h:
                    z = z[:, 1:-1]
                if crop_w:
                    z = z[:, :, 1:-1]
        _, synthesis = _level1(biort, work, dev)
        out = _Level1Synthesis.apply(z, band(0, z.shape[-2] // 2, z.shape[-1] // 2), synthesis)
    return out.reshape(n, c, *out.shape[-2:]).to(lowpass.dtype)


def _band_sizes(lowpass: Tensor, highpasses: Sequence[Tensor | None]) -> list[tuple[int, int] | None]:
    """Spatial sizes of the given bands (None for missing ones); checks the coarsest band against the lowpass."""
    sizes: list[tuple[int, int] | None] = [None if y is None else (y.shape[3], y.shape[4]) for y in highpasses]
    hl, wl = lowpass.shape[-2:]
    last = sizes[-1]
    if last is None:
        if hl % 2 or wl % 2:
            raise ValueError(
                f"lowpass of shape {tuple(lowpass.shape)} must have even H and W to be inverted (coarsest band None)"
            )
    elif (hl, wl) != (2 * last[0], 2 * last[1]):
        j = len(highpasses)
        raise ValueError(
            f"lowpass of shape {tuple(lowpass.shape)} does not match highpasses[{j - 1}] of shape"
            f" {tuple(highpasses[-1].shape)}: the lowpass must be twice the coarsest band's size, i.e."
            f" {(2 * last[0], 2 * last[1])}"
        )
    return sizes
