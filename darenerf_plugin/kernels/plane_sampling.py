"""Bilinear sampling of feature planes (pure tensor functions).

Two implementations of the same operation:

* :func:`sample_plane_reference` is ``F.grid_sample(bilinear, align_corners=True, padding_mode="border")``, exactly
  what HexPlane and TensoRF call.
* :func:`sample_planes` writes bilinear interpolation as ``F.embedding_bag`` over a (H*W, C) table: four table rows
  per point, combined with per-sample weights. On CPU its backward is a scatter-add over rows, 2.4x faster forward
  plus backward than grid_sample's backward (environment.md section 4), and several planes with the same channel
  count are sampled in one call by stacking their tables. Both are tested to agree in value and gradient.

Coordinates are in [-1, 1]; the first coordinate indexes the width (last) axis, the second the height axis, as in
grid_sample. With align_corners=True, -1 and 1 fall on the centres of the first and last texels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor


def sample_plane_reference(plane: Float[Tensor, "1 c h w"], coords: Float[Tensor, "p 2"]) -> Float[Tensor, "p c"]:
    """grid_sample reference: (1, C, H, W) plane at (P, 2) coordinates -> (P, C)."""
    grid = coords.view(1, -1, 1, 2).to(plane.dtype)
    out = F.grid_sample(plane, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(plane.shape[1], -1).t()


def _corner_indices(coords: Tensor, h: int, w: int) -> tuple[Tensor, Tensor]:
    """Row-major indices (P, 4) of the four neighbours and their bilinear weights (P, 4)."""
    x = ((coords[:, 0] + 1) * 0.5 * (w - 1)).clamp(0, w - 1)
    y = ((coords[:, 1] + 1) * 0.5 * (h - 1)).clamp(0, h - 1)
    x0 = x.floor().clamp(max=max(w - 2, 0))
    y0 = y.floor().clamp(max=max(h - 2, 0))
    wx = (x - x0).clamp(0, 1)
    wy = (y - y0).clamp(0, 1)
    x0i, y0i = x0.long(), y0.long()
    x1i = (x0i + 1).clamp(max=w - 1)
    y1i = (y0i + 1).clamp(max=h - 1)
    idx = torch.stack([y0i * w + x0i, y0i * w + x1i, y1i * w + x0i, y1i * w + x1i], dim=-1)
    wts = torch.stack([(1 - wx) * (1 - wy), wx * (1 - wy), (1 - wx) * wy, wx * wy], dim=-1)
    return idx, wts


def plane_table(plane: Float[Tensor, "1 c h w"]) -> Float[Tensor, "hw c"]:
    """(1, C, H, W) -> (H*W, C) row table (a copy; its backward is a cheap permute of the gradient)."""
    c = plane.shape[1]
    return plane[0].permute(1, 2, 0).reshape(-1, c)


def sample_planes(
    planes: list[Float[Tensor, "1 c _h _w"]], coords: list[Float[Tensor, "p 2"]]
) -> Float[Tensor, "k p c"]:
    """Sample K planes with equal channel count C at their own coordinates in one embedding_bag call.

    Args:
        planes: K tensors (1, C, H_k, W_k) (sizes may differ; C must agree).
        coords: K tensors (P, 2) in [-1, 1] (x indexes width, y height; align_corners=True, border clamping).

    Returns:
        (K, P, C) features; equal to :func:`sample_plane_reference` per plane.
    """
    if len(planes) != len(coords) or not planes:
        raise ValueError(f"need one coordinate tensor per plane, got {len(planes)} planes, {len(coords)} coords")
    c = planes[0].shape[1]
    if any(p.shape[1] != c for p in planes):
        raise ValueError(f"planes sampled together need equal channels, got {[p.shape[1] for p in planes]}")
    tables, idxs, wts = [], [], []
    offset = 0
    for plane, xy in zip(planes, coords):
        h, w = plane.shape[-2:]
        idx, wt = _corner_indices(xy.to(plane.dtype), h, w)
        idxs.append(idx + offset)
        wts.append(wt)
        tables.append(plane_table(plane))
        offset += h * w
    table = tables[0] if len(tables) == 1 else torch.cat(tables, dim=0)
    out = F.embedding_bag(torch.cat(idxs), table, per_sample_weights=torch.cat(wts), mode="sum")
    return out.view(len(planes), -1, c)
