"""Full-reference image metrics: PSNR, SSIM, MS-SSIM and D-SSIM, as pure torch functions.

Layout
------
Every function takes two images of the same shape, channels last, float values in ``[0, data_range]``
(``data_range`` defaults to 1: images are floats in [0, 1]):

* ``(H, W, C)``   one image -> a 0-dim tensor;
* ``(N, H, W, C)`` a batch   -> a ``(N,)`` tensor, one value per image (never averaged over the batch, so that
  the caller decides how to aggregate; the benchmark convention is the mean of the per-image values).

``C`` is normally 3 (RGB); any ``C >= 1`` works, and channels are treated independently and then averaged, as
skimage (``channel_axis=-1``) and pytorch_msssim do. The result is float64 on the input's device: the SSIM
variances are differences of filtered squares (``E[x^2] - E[x]^2``), which lose ~1e-6 in float32, and the
reference implementations we test against (skimage) work in float64. All functions are differentiable.

Inputs are used as given (no clamping): clamp renders to ``[0, 1]`` before calling, as HexPlane does.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = [
    "MS_SSIM_WEIGHTS",
    "SSIM_WIN_SIZE",
    "SSIM_SIGMA",
    "psnr",
    "ssim",
    "ms_ssim",
    "ms_ssim_levels",
    "dssim",
    "finite_or_none",
]

#: Gaussian window of SSIM: sigma 1.5 truncated at 3.5 sigma gives radius ``int(3.5 * 1.5 + 0.5) = 5``, i.e. 11 taps
#: (skimage ``structural_similarity(gaussian_weights=True)``; also pytorch_msssim's ``win_size=11`` default and
#: mip-NeRF's ``filter_size=11``).
SSIM_SIGMA = 1.5
SSIM_WIN_SIZE = 2 * int(3.5 * SSIM_SIGMA + 0.5) + 1
_K1, _K2 = 0.01, 0.03

#: Per-scale exponents of MS-SSIM (Wang, Simoncelli & Bovik 2003; pytorch_msssim's default ``weights``).
MS_SSIM_WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)


# ----------------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------------
def _check_pair(pred: Tensor, gt: Tensor) -> tuple[Tensor, Tensor, bool]:
    """Validate a pair of images and return them as float64 ``(N, C, H, W)`` plus whether a batch was given."""
    if not isinstance(pred, Tensor) or not isinstance(gt, Tensor):
        raise TypeError(f"pred and gt must be torch tensors, got {type(pred).__name__} and {type(gt).__name__}")
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt must have the same shape, got {tuple(pred.shape)} and {tuple(gt.shape)}")
    if pred.ndim not in (3, 4):
        raise ValueError(f"expected images of shape (H, W, C) or (N, H, W, C), got {tuple(pred.shape)}")
    if not (pred.is_floating_point() and gt.is_floating_point()):
        raise TypeError(f"expected float images in [0, 1], got {pred.dtype} and {gt.dtype}")
    batched = pred.ndim == 4
    if not batched:
        pred, gt = pred[None], gt[None]
    if pred.shape[0] == 0:
        raise ValueError("empty batch")
    x = pred.to(torch.float64).permute(0, 3, 1, 2)
    y = gt.to(torch.float64, copy=False).to(x.device).permute(0, 3, 1, 2)
    return x, y, batched


def _finish(values: Tensor, batched: bool) -> Tensor:
    return values if batched else values[0]


def _gaussian_window(dtype: torch.dtype, device: torch.device) -> Tensor:
    """1-D normalised Gaussian, ``exp(-x^2 / (2 sigma^2))`` for ``x = -5..5``.

    Same taps as scipy.ndimage's ``_gaussian_kernel1d`` (used by skimage.filters.gaussian) and as pytorch_msssim's
    ``_fspecial_gauss_1d(11, 1.5)``.
    """
    coords = torch.arange(SSIM_WIN_SIZE, dtype=dtype, device=device) - SSIM_WIN_SIZE // 2
    g = torch.exp(-(coords**2) / (2 * SSIM_SIGMA**2))
    return g / g.sum()


def _blur_valid(x: Tensor, win: Tensor) -> Tensor:
    """Separable Gaussian filter of ``(N, C, H, W)`` keeping only the fully-covered ("valid") outputs.

    skimage filters with ``mode='reflect'`` and then ``crop(S, pad)`` removes ``pad = (win_size - 1) // 2`` pixels
    on every side of the SSIM map before averaging; the surviving pixels are exactly those whose 11x11 window lies
    inside the image, so the reflected border never contributes and a valid convolution gives the same numbers.
    pytorch_msssim and mip-NeRF also use valid convolutions.
    """
    c = x.shape[1]
    k = win.shape[0]
    x = F.conv2d(x, win.view(1, 1, k, 1).expand(c, 1, k, 1), groups=c)
    return F.conv2d(x, win.view(1, 1, 1, k).expand(c, 1, 1, k), groups=c)


def _ssim_and_cs(x: Tensor, y: Tensor, win: Tensor, data_range: float) -> tuple[Tensor, Tensor]:
    """Mean SSIM and mean contrast-structure term per image and channel, each ``(N, C)``.

    Population (not sample) covariance, as ``use_sample_covariance=False`` in skimage and pytorch_msssim's
    ``compensation = 1``; C1 = (0.01 L)^2, C2 = (0.03 L)^2.
    """
    c1 = (_K1 * data_range) ** 2
    c2 = (_K2 * data_range) ** 2
    mu_x = _blur_valid(x, win)
    mu_y = _blur_valid(y, win)
    var_x = _blur_valid(x * x, win) - mu_x * mu_x
    var_y = _blur_valid(y * y, win) - mu_y * mu_y
    cov = _blur_valid(x * y, win) - mu_x * mu_y
    cs_map = (2 * cov + c2) / (var_x + var_y + c2)
    ssim_map = (2 * mu_x * mu_y + c1) / (mu_x * mu_x + mu_y * mu_y + c1) * cs_map
    return ssim_map.flatten(2).mean(-1), cs_map.flatten(2).mean(-1)


def _check_min_size(h: int, w: int, what: str) -> None:
    if min(h, w) < SSIM_WIN_SIZE:
        raise ValueError(
            f"{what} needs images of at least {SSIM_WIN_SIZE}x{SSIM_WIN_SIZE} pixels (the Gaussian window), got {h}x{w}"
        )


# ----------------------------------------------------------------------------------------------------------------
# metrics
# ----------------------------------------------------------------------------------------------------------------
def psnr(pred: Tensor, gt: Tensor, *, data_range: float = 1.0) -> Tensor:
    """Peak signal-to-noise ratio, ``-10 log10(MSE / data_range^2)`` in dB, per image.

    The MSE is taken over all pixels and channels of one image; for a batch the PSNR of each image is returned
    (the benchmark reports the mean of per-image PSNRs, not the PSNR of the pooled MSE).

    MSE = 0 (identical images) returns ``+inf``: that is the mathematically correct value and keeps averages honest
    (a cap such as 100 dB would silently enter means). ``inf`` is not valid JSON, so whoever serialises a metric must
    pass it through :func:`finite_or_none` (which maps ``inf``/``nan`` to ``None`` -> ``null``).

    Args:
        pred: ``(H, W, C)`` or ``(N, H, W, C)`` float image(s) in ``[0, data_range]``.
        gt: same shape as ``pred``.
        data_range: the peak value (1 for ``[0, 1]`` images).

    Returns:
        float64 tensor, 0-dim for one image or ``(N,)`` for a batch; ``+inf`` where MSE is 0.
    """
    x, y, batched = _check_pair(pred, gt)
    mse = ((x - y) ** 2).flatten(1).mean(1)
    # log10(0) = -inf, so MSE = 0 gives +inf by IEEE arithmetic, and a NaN render stays NaN (never hidden as inf).
    val = -10.0 * torch.log10(mse / data_range**2)
    return _finish(val, batched)


def ssim(pred: Tensor, gt: Tensor, *, data_range: float = 1.0) -> Tensor:
    """Gaussian-window SSIM (11 taps, sigma 1.5), per image, averaged over channels.

    Equals ``skimage.metrics.structural_similarity(pred, gt, gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False, data_range=data_range, channel_axis=-1)`` (tested to 1e-6), including skimage's
    border handling: the SSIM map is averaged only over pixels at least 5 px (the filter radius) from the border,
    i.e. the valid-convolution region. This is also mip-NeRF's ``compute_ssim`` and pytorch_msssim's ``ssim``.

    Args:
        pred: ``(H, W, C)`` or ``(N, H, W, C)`` float image(s) in ``[0, data_range]``, ``H, W >= 11``.
        gt: same shape as ``pred``.
        data_range: the dynamic range (1 for ``[0, 1]`` images).

    Returns:
        float64 tensor, 0-dim for one image or ``(N,)`` for a batch.

    Raises:
        ValueError: shapes differ, or an image side is smaller than 11 px (skimage raises too).
    """
    x, y, batched = _check_pair(pred, gt)
    _check_min_size(x.shape[2], x.shape[3], "ssim")
    win = _gaussian_window(x.dtype, x.device)
    s, _ = _ssim_and_cs(x, y, win, data_range)
    # skimage averages per-channel means; all channels have the same number of pixels, so this is the same.
    return _finish(s.mean(1), batched)


def ms_ssim_levels(height: int, width: int) -> int:
    """Number of MS-SSIM scales used for an image of this size (the small-image rule of :func:`ms_ssim`).

    A scale ``s`` (0-based) is usable when its smaller side, ``ceil(min(H, W) / 2^s)`` after the ceil-mode average
    pooling, still holds the 11-tap window. At most 5 scales are used; images of at least 161 px per side use all 5,
    exactly the images pytorch_msssim accepts (it asserts ``min(H, W) > 160``).

    Args:
        height: image height in pixels.
        width: image width in pixels.

    Returns:
        The number of scales, 0 if even the full-resolution image is smaller than the window.
    """
    side = min(height, width)
    levels = 0
    while levels < len(MS_SSIM_WEIGHTS) and side >= SSIM_WIN_SIZE:
        levels += 1
        side = (side + 1) // 2  # pytorch_msssim pools odd sides with padding 1 -> ceil(side / 2)
    return levels


def ms_ssim(pred: Tensor, gt: Tensor, *, data_range: float = 1.0) -> Tensor:
    """Multi-scale SSIM, per image, as pytorch_msssim computes it (for images of at least 161 px per side).

    Algorithm (pytorch_msssim ``ms_ssim``, same numbers to 1e-5 for ``min(H, W) >= 161``): at each scale compute the
    valid-window Gaussian SSIM terms (11 taps, sigma 1.5, per channel); keep ``relu(cs)`` (contrast-structure) at
    every scale but the last and ``relu(ssim)`` at the last; between scales downsample by ``avg_pool2d(kernel 2)``
    with ``padding = side % 2`` (pytorch_msssim's choice: odd sides get a zero pad that is counted in the average,
    so ``ceil(side / 2)`` outputs); combine ``prod_s value_s ** w_s`` per channel with the standard weights
    ``(0.0448, 0.2856, 0.3001, 0.2363, 0.1333)``; then average the channels.

    Small-image rule (our deviation; pytorch_msssim asserts ``min(H, W) > 160``): use only the first ``M`` scales
    that still hold the 11-tap window, ``M = ms_ssim_levels(H, W)`` (a scale of side ``>= 11``), with the first ``M``
    weights renormalised to sum to 1; the last used scale contributes the full SSIM, as the coarsest scale does in
    the standard definition. E.g. 100x100 (sides 100/50/25/13) and 128x96 (96/48/24/12) use M = 4 scales with
    weights ``w[:4] / 0.8668``. The window is never shrunk, and no dimension is left unfiltered (pytorch_msssim's
    fallback for sides below the window). For M = 5 the weights are used unchanged (they sum to 1.0001), so the
    result is pytorch_msssim's. Identical images give exactly 1 for any M.

    Args:
        pred: ``(H, W, C)`` or ``(N, H, W, C)`` float image(s) in ``[0, data_range]``, ``H, W >= 11``.
        gt: same shape as ``pred``.
        data_range: the dynamic range (1 for ``[0, 1]`` images).

    Returns:
        float64 tensor in ``[0, 1]``, 0-dim for one image or ``(N,)`` for a batch.

    Raises:
        ValueError: shapes differ, or an image side is smaller than 11 px.
    """
    x, y, batched = _check_pair(pred, gt)
    _check_min_size(x.shape[2], x.shape[3], "ms_ssim")
    levels = ms_ssim_levels(x.shape[2], x.shape[3])
    weights = torch.tensor(MS_SSIM_WEIGHTS[:levels], dtype=x.dtype, device=x.device)
    if levels < len(MS_SSIM_WEIGHTS):
        weights = weights / weights.sum()
    win = _gaussian_window(x.dtype, x.device)
    values = []
    for level in range(levels):
        s, cs = _ssim_and_cs(x, y, win, data_range)
        if level < levels - 1:
            # relu as pytorch_msssim: a negative cs raised to a fractional power would be NaN
            values.append(torch.relu(cs))
            padding = [side % 2 for side in x.shape[2:]]
            x = F.avg_pool2d(x, kernel_size=2, padding=padding)
            y = F.avg_pool2d(y, kernel_size=2, padding=padding)
        else:
            values.append(torch.relu(s))
    stacked = torch.stack(values, dim=0)  # (levels, N, C)
    per_channel = torch.prod(stacked ** weights.view(-1, 1, 1), dim=0)  # (N, C)
    return _finish(per_channel.mean(1), batched)


def dssim(pred: Tensor, gt: Tensor, *, data_range: float = 1.0) -> Tensor:
    """Structural dissimilarity ``(1 - MS-SSIM) / 2`` (the Plenoptic-video benchmark's "D-SSIM").

    Uses :func:`ms_ssim`, including its small-image rule. Note HexPlane's code logs MS-SSIM itself, not D-SSIM.

    Args:
        pred: ``(H, W, C)`` or ``(N, H, W, C)`` float image(s) in ``[0, data_range]``, ``H, W >= 11``.
        gt: same shape as ``pred``.
        data_range: the dynamic range (1 for ``[0, 1]`` images).

    Returns:
        float64 tensor in ``[0, 0.5]``, 0-dim for one image or ``(N,)`` for a batch.
    """
    return (1.0 - ms_ssim(pred, gt, data_range=data_range)) / 2.0


def finite_or_none(value: float | Tensor | None) -> float | None:
    """Make a metric JSON-safe: a finite float, or ``None`` (JSON ``null``) for ``inf``/``nan``/``None``.

    Use it when writing metrics (e.g. the ``+inf`` PSNR of a perfect reconstruction) with ``json.dump``, which
    would otherwise write the non-standard tokens ``Infinity``/``NaN``.

    Args:
        value: a Python number, a one-element tensor, or ``None``.

    Returns:
        ``float(value)`` if finite, else ``None``.
    """
    if value is None:
        return None
    if isinstance(value, Tensor):
        if value.numel() != 1:
            raise ValueError(f"expected a single value, got a tensor of shape {tuple(value.shape)}")
        value = value.item()
    value = float(value)
    return value if math.isfinite(value) else None
