"""Volume rendering (pure tensor functions)."""

import torch
from jaxtyping import Float
from torch import Tensor


def render_weights(
    sigma: Float[Tensor, "r s"], deltas: Float[Tensor, "r s"]
) -> tuple[Float[Tensor, "r s"], Float[Tensor, "r s"]]:
    """Quadrature weights w_i = T_i * alpha_i of the volume rendering integral.

    Transmittance comes from an *exclusive cumulative sum* of optical depths, T_i = exp(-sum_{j<i} sigma_j delta_j),
    never from a running product of (1 - alpha_j) (which underflows to denormals and loses gradients on long rays);
    alpha_i = 1 - exp(-sigma_i delta_i) is computed as -expm1(-x) so that tiny optical depths keep their precision.
    With sigma up to 1e6 or 0 everything stays finite: exp of a large negative number is 0, never NaN.

    Returns:
        weights (R, S) and alpha (R, S).
    """
    tau = sigma * deltas
    alpha = -torch.expm1(-tau)
    # exclusive sum from the preceding samples only: cumsum(tau) - tau cancels catastrophically when tau_i dwarfs
    # the sum in front of it (0.5 + 1e7 rounds to 1e7 in float32, so T_i became 1) and is inf - inf = NaN for an
    # infinite density (tests/numerics/test_volume_extremes.py)
    excl = torch.cat([torch.zeros_like(tau[..., :1]), torch.cumsum(tau[..., :-1], dim=-1)], dim=-1)
    trans = torch.exp(-excl.clamp(min=0))
    return trans * alpha, alpha


def composite(
    weights: Float[Tensor, "r s"],
    rgb: Float[Tensor, "r s 3"],
    z: Float[Tensor, "r s"],
    background: Float[Tensor, "r 3"] | None,
) -> tuple[Float[Tensor, "r 3"], Float[Tensor, " r"], Float[Tensor, " r"]]:
    """Colour, accumulated opacity and expected depth; the background fills the remaining transmittance.

    Returns:
        rgb (R, 3), accumulation (R,), depth (R,) (for rays with no weight the depth is 0).
    """
    acc = weights.sum(dim=-1)
    color = (weights[..., None] * rgb).sum(dim=-2)
    if background is not None:
        color = color + (1.0 - acc)[:, None] * background
    depth = (weights * z).sum(dim=-1)
    return color, acc, depth


def distortion_loss(
    weights: Float[Tensor, "r s"],
    z: Float[Tensor, "r s"],
    deltas: Float[Tensor, "r s"],
    t_min: Float[Tensor, " r"],
    t_max: Float[Tensor, " r"],
) -> Float[Tensor, " r"]:
    """mip-NeRF 360's distortion loss per ray (Barron et al. 2022, eq. 15), on ray distances normalised to [0, 1].

    L = sum_ij w_i w_j |s_i - s_j| + 1/3 sum_i w_i^2 ds_i, with s the sample positions and ds the interval lengths
    over each ray's sampled interval [t_min, t_max]. It is small when a ray's weight sits in one compact interval
    and large when it is split between a floater and a surface behind it. The double sum is evaluated in O(S) from
    exclusive running sums (the samples are sorted along the ray): sum_ij = 2 sum_i w_i (s_i W_<i - (ws)_<i).

    Returns:
        the loss of each ray (R,).
    """
    span = (t_max - t_min).clamp(min=1e-12)[:, None]
    s = (z - t_min[:, None]) / span
    ds = deltas / span
    ws = weights * s
    w_before = torch.cumsum(weights, dim=-1) - weights
    ws_before = torch.cumsum(ws, dim=-1) - ws
    cross = 2 * (weights * (s * w_before - ws_before)).sum(dim=-1)
    return cross + (weights.square() * ds).sum(dim=-1) / 3
