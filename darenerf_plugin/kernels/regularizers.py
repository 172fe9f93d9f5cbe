"""Regularisers on decoded planes (pure tensor functions)."""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor

from darenerf_plugin.kernels import native


def total_variation(plane: Float[Tensor, "1 c h w"] | Float[Tensor, "1 c 6 h w 2"],
                    width_weight: float = 1.0, weight: float = 1.0) -> Tensor:
    """HexPlane's TV times the loss weight: 2 * weight * (sum (dH P)^2 / n_H + width_weight * sum (dW P)^2 / n_W).

    n_H and n_W are the element counts of the finite differences, so TV is a mean and does not grow with the
    resolution. For spatio-temporal planes the width axis is time and HexPlane weights it by 2
    (``TV_t_s_ratio``); lines (width 1) have no width term. ``plane`` is a plane (1, C, H, W) or a DTCWT subband map
    (1, C, 6, H, W, 2), whose every orientation and real or imaginary part is a map of its own (the same value as
    the TV of its (1, 12 C, H, W) rearrangement, without the copy). On CPU the compiled kernel computes the value
    and the gradient in one pass (``kernels/tv_cpu.cpp``), with ``weight`` applied there, so that a term summed
    into the loss costs no extra pass in the backward; :func:`total_variation_reference` is its twin.
    """
    b, h, w, k = _tv_layout(plane)
    if plane.device.type == "cpu" and plane.dtype in (torch.float32, torch.float64) and native.available():
        return native.TotalVariation.apply(plane, b, h, w, k, width_weight, weight)
    return total_variation_reference(plane, width_weight, weight)


def total_variation_reference(plane: Tensor, width_weight: float = 1.0, weight: float = 1.0) -> Tensor:
    """:func:`total_variation` in PyTorch operations (any device; the compiled kernel's twin)."""
    hd, wd = (-2, -1) if plane.dim() == 4 else (3, 4)
    out = plane.new_zeros(())
    if plane.shape[hd] > 1:
        dh = plane.narrow(hd, 1, plane.shape[hd] - 1) - plane.narrow(hd, 0, plane.shape[hd] - 1)
        out = out + dh.square().sum() / dh.numel()
    if plane.shape[wd] > 1:
        dw = plane.narrow(wd, 1, plane.shape[wd] - 1) - plane.narrow(wd, 0, plane.shape[wd] - 1)
        out = out + width_weight * dw.square().sum() / dw.numel()
    return (2.0 * weight) * out


def _tv_layout(plane: Tensor) -> tuple[int, int, int, int]:
    """(B, H, W, K) of the kernel's view: rows B * H of W * K values, K interleaved values per texel."""
    if plane.dim() == 4:
        n, c, h, w = plane.shape
        return n * c, h, w, 1
    if plane.dim() == 6 and plane.shape[2] == 6 and plane.shape[5] == 2:
        n, c, o, h, w, r = plane.shape
        return n * c * o, h, w, r
    raise ValueError(f"TV takes a plane (1, C, H, W) or a subband map (1, C, 6, H, W, 2), got {tuple(plane.shape)}")


def positional_encoding(x: Float[Tensor, "p d"], n_freqs: int) -> Float[Tensor, "p e"]:
    """[sin(2^k x), cos(2^k x)] for k < n_freqs (TensoRF / HexPlane order: all sines, then all cosines; no pi)."""
    if n_freqs == 0:
        return x.new_zeros(x.shape[0], 0)
    freqs = 2.0 ** torch.arange(n_freqs, device=x.device, dtype=x.dtype)
    xf = (x[..., None] * freqs).reshape(x.shape[0], -1)
    return torch.cat([torch.sin(xf), torch.cos(xf)], dim=-1)
