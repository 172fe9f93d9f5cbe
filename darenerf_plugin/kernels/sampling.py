"""Sample placement along rays (pure tensor functions)."""

import torch
from jaxtyping import Bool, Float
from torch import Tensor


def stratified_samples(
    t_min: Float[Tensor, " r"],
    t_max: Float[Tensor, " r"],
    step: float,
    n_samples: int,
    jitter: Float[Tensor, " r"] | None = None,
) -> tuple[Float[Tensor, "r s"], Float[Tensor, "r s"], Bool[Tensor, "r s"]]:
    """Evenly spaced samples from t_min with a per-ray random offset (TensoRF's sampler).

    Sample i of ray r sits at t_min + (i + u_r) * step with u_r in [0, 1) drawn per ray (``jitter``; None at test
    time gives u = 0.5, the bin centre). HexPlane shares one offset across the batch; a per-ray offset decorrelates
    the rays and is what TensoRF does. Samples beyond t_max are marked invalid. Each sample's interval length is
    ``step`` (the last valid one is cut at t_max).

    Returns:
        z (R, S) sample positions, deltas (R, S) interval lengths, valid (R, S).
    """
    r = t_min.shape[0]
    i = torch.arange(n_samples, device=t_min.device, dtype=t_min.dtype)[None, :]
    u = jitter[:, None] if jitter is not None else torch.full((r, 1), 0.5, device=t_min.device, dtype=t_min.dtype)
    z = t_min[:, None] + (i + u) * step
    valid = z < t_max[:, None]
    starts = t_min[:, None] + i * step
    ends = torch.minimum(starts + step, t_max[:, None])
    deltas = (ends - starts).clamp(min=0)
    return z, deltas, valid


def samples_for_box(box_size: Float[Tensor, " 3"], reso: Tensor, step_ratio: float, max_samples: int) -> tuple[float, int]:
    """Step size and sample count for a voxel grid (TensoRF's rule).

    The step is ``step_ratio`` voxels (mean voxel edge over the three axes), and the count covers the box diagonal:
    n = min(max_samples, ||box|| / step).
    """
    units = box_size / (reso.to(box_size.dtype) - 1).clamp(min=1)
    step = float(units.mean() * step_ratio)
    n = int(torch.linalg.norm(box_size) / step) + 1
    return step, min(max_samples, n)
