"""Evaluation metrics: PSNR, SSIM, MS-SSIM / D-SSIM (:mod:`.metrics`) and LPIPS v0.1 (:mod:`.lpips`).

All take channels-last images, ``(H, W, 3)`` or ``(N, H, W, 3)``, float in ``[0, 1]``, and return one value per
image. LPIPS raises :class:`LPIPSUnavailable` (with a one-line reason) when its weights are not installed.
"""

from darenerf_plugin.eval.lpips import LPIPS, LPIPSUnavailable, lpips_available, lpips_distance
from darenerf_plugin.eval.metrics import dssim, finite_or_none, ms_ssim, ms_ssim_levels, psnr, ssim

__all__ = [
    "LPIPS",
    "LPIPSUnavailable",
    "dssim",
    "finite_or_none",
    "lpips_available",
    "lpips_distance",
    "ms_ssim",
    "ms_ssim_levels",
    "psnr",
    "ssim",
]
