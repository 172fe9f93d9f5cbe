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
