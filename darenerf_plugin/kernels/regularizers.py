"""Regularisers on decoded planes (pure tensor functions)."""

import torch
from jaxtyping import Float
from torch import Tensor


def total_variation(plane: Float[Tensor, "1 c h w"], width_weight: float = 1.0) -> Tensor:
    """HexPlane's TV: 2 * (sum (dH P)^2 / n_H + width_weight * sum (dW P)^2 / n_W).

    n_H and n_W are the element counts of the finite differences, so TV is a mean and does not grow with the
    resolution. For spatio-temporal planes the width axis is time and HexPlane weights it by 2
    (``TV_t_s_ratio``); lines (width 1) have no width term.
    """
    out = plane.new_zeros(())
    if plane.shape[-2] > 1:
        dh = plane[..., 1:, :] - plane[..., :-1, :]
        out = out + dh.square().sum() / dh.numel()
    if plane.shape[-1] > 1:
        dw = plane[..., :, 1:] - plane[..., :, :-1]
        out = out + width_weight * dw.square().sum() / dw.numel()
    return 2.0 * out


def positional_encoding(x: Float[Tensor, "p d"], n_freqs: int) -> Float[Tensor, "p e"]:
    """[sin(2^k x), cos(2^k x)] for k < n_freqs (TensoRF / HexPlane order: all sines, then all cosines; no pi)."""
    if n_freqs == 0:
        return x.new_zeros(x.shape[0], 0)
    freqs = 2.0 ** torch.arange(n_freqs, device=x.device, dtype=x.dtype)
    xf = (x[..., None] * freqs).reshape(x.shape[0], -1)
    return torch.cat([torch.sin(xf), torch.cos(xf)], dim=-1)
