"""Bilinear sampling of feature planes (pure tensor functions).

Two implementations of the same operation:

* :func:`sample_plane_reference` is ``F.grid_sample(bilinear, align_corners=True, padding_mode="border")``, exactly
  what HexPlane and TensoRF call.
* :func:`sample_planes` writes bilinear interpolation as a gather of four rows of a (H*W, C) table per point,
  combined with per-point weights, and samples several planes with the same channel count in one call by stacking
  their tables. Backends: ``"embedding_bag"`` (pure PyTorch; on CPU 2.4x faster forward plus backward than
  grid_sample, BENCHMARKS.md; its backward sorts the indices), ``"native"`` (the compiled CPU kernel of
  :mod:`.native`, whose backward is a sort-free scatter-add), and ``"auto"`` (native on CPU when it builds,
  embedding_bag otherwise, which is also the CUDA path). All are tested to agree in value and gradient. Without a
gradient to compute, the native pair sampler runs a forward-only kernel that keeps nothing for a backward
(bit-identical values; BENCHMARKS.md, "Rendering: the forward-only path").

Coordinates are in [-1, 1]; the first coordinate indexes the width (last) axis, the second the height axis, as in
grid_sample. With align_corners=True, -1 and 1 fall on the centres of the first and last texels.
"""

import dataclasses
from typing import Literal

import torch
import torch.nn.functional as F

from jaxtyping import Float
from torch import Tensor

from darenerf_plugin.kernels import native

Backend = Literal["auto", "native", "embedding_bag"]


def sample_plane_reference(plane: Float[Tensor, "1 c h w"], coords: Float[Tensor, "p 2"]) -> Float[Tensor, "p c"]:
    """grid_sample reference: (1, C, H, W) plane at (P, 2) coordinates -> (P, C)."""
    grid = coords.view(1, -1, 1, 2).to(plane.dtype)
    out = F.grid_sample(plane, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(plane.shape[1], -1).t()


def _corner_indices(coords: Tensor, h: int, w: int) -> tuple[Tensor, Tensor]:
    """Row-major indices (P, 4) of the four neighbours and their bilinear weights (P, 4).

    A point with a NaN coordinate gets the indices of the first texels and NaN weights: NaN features, never an
    index outside the plane (``.long()`` of NaN is undefined); the compiled kernel does the same.
    """
    nan = torch.isnan(coords).any(-1)
    coords = coords.masked_fill(nan[:, None], -1.0)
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
    return idx, wts.masked_fill(nan[:, None], float("nan"))


def plane_table(plane: Float[Tensor, "1 c h w"]) -> Float[Tensor, "hw c"]:
    """(1, C, H, W) -> (H*W, C) row table (a copy; its backward is a cheap permute of the gradient)."""
    c = plane.shape[1]
    return plane[0].permute(1, 2, 0).reshape(-1, c)


def sample_planes(
    planes: list[Float[Tensor, "1 c _h _w"]], coords: list[Float[Tensor, "p 2"]], backend: Backend = "auto"
) -> Float[Tensor, "k p c"]:
    """Sample K planes with equal channel count C at their own coordinates in one call.

    Args:
        planes: K tensors (1, C, H_k, W_k) (sizes may differ; C must agree).
        coords: K tensors (P, 2) in [-1, 1] (x indexes width, y height; align_corners=True, border clamping).
        backend: see the module docstring.

    Returns:
        (K, P, C) features; equal to :func:`sample_plane_reference` per plane.
    """
    if len(planes) != len(coords) or not planes:
        raise ValueError(f"need one coordinate tensor per plane, got {len(planes)} planes, {len(coords)} coords")
    points = torch.cat(coords, dim=1)
    axes = [(2 * k, 2 * k + 1) for k in range(len(planes))]
    return sample_planes_at(planes, points, axes, backend)


def sample_planes_at(
    planes: list[Float[Tensor, "1 c _h _w"]],
    points: Float[Tensor, "p d"],
    axes: list[tuple[int, int]],
    backend: Backend = "auto",
) -> Float[Tensor, "k p c"]:
    """Sample plane k at (points[:, axes[k][0]], points[:, axes[k][1]]) for k = 1..K, in one call.

    The field passes its normalised (x, y, z, t) samples once and names the two columns each plane reads, so no
    per-plane coordinate tensors are built.

    Args:
        planes: K tensors (1, C, H_k, W_k) with equal C.
        points: (P, D) coordinates in [-1, 1].
        axes: K pairs of column indices (width coordinate, height coordinate).
        backend: see the module docstring.

    Returns:
        (K, P, C).
    """
    c = planes[0].shape[1]
    if any(p.shape[1] != c for p in planes):
        raise ValueError(f"planes sampled together need equal channels, got {[p.shape[1] for p in planes]}")
    if len(axes) != len(planes):
        raise ValueError(f"{len(planes)} planes but {len(axes)} axis pairs")
    points = points.to(planes[0].dtype)
    tables = [plane_table(p) for p in planes]
    table = tables[0] if len(tables) == 1 else torch.cat(tables, dim=0)
    dims = _row_dims(planes)
    if _use_native(backend, table.device):
        return native.PlaneSample.apply(table, points, torch.tensor(axes, dtype=torch.long), dims)
    return _embedding_bag_sample(table, dims, points, axes)


def _row_dims(planes: list[Tensor]) -> Tensor:
    """(K, 3) first row, height and width of each plane in the table that stacks ``planes`` in order."""
    offset, dims = 0, []
    for p in planes:
        h, w = p.shape[-2:]
        dims.append((offset, h, w))
        offset += h * w
    return torch.tensor(dims, dtype=torch.long)


def _use_native(backend: Backend, device: torch.device) -> bool:
    use = backend == "native" or (backend == "auto" and device.type == "cpu" and native.available())
    if use and not native.available():
        raise RuntimeError("the native plane-sampling kernel could not be built (see the earlier warning)")
    return use


def _embedding_bag_sample(table: Tensor, dims: Tensor, points: Tensor, axes: list[tuple[int, int]]) -> Tensor:
    """The pure-PyTorch path: (K, P, C) samples of the planes stacked in ``table`` (rows ``dims``)."""
    idxs, wts = [], []
    for (a, b), (off, h, w) in zip(axes, dims.tolist()):
        idx, wt = _corner_indices(points[:, [a, b]], h, w)
        idxs.append(idx + off)
        wts.append(wt)
    out = F.embedding_bag(torch.cat(idxs), table, per_sample_weights=torch.cat(wts), mode="sum")
    return out.view(len(axes), -1, table.shape[1])


@dataclasses.dataclass(frozen=True)
class PairTable:
    """K plane pairs stacked in one (N, C) row table, as the pair sampler reads them.

    ``dims_a`` / ``dims_b`` (K, 3) hold each plane's first row in ``table`` and its height and width. Built by
    :func:`pair_table`; a caller that samples the same planes many times without gradients (rendering in chunks)
    builds it once and passes it to every call instead of re-stacking the planes per call."""

    table: Float[Tensor, "n c"]
    dims_a: Tensor
    dims_b: Tensor


def pair_table(planes_a: list[Float[Tensor, "1 c _h _w"]], planes_b: list[Float[Tensor, "1 c _h _w"]]) -> PairTable:
    """Stack K plane pairs (all with the same channel count) into one :class:`PairTable`."""
    k = len(planes_a)
    planes = list(planes_a) + list(planes_b)
    c = planes[0].shape[1]
    if any(p.shape[1] != c for p in planes) or len(planes_b) != k:
        raise ValueError("pairs sampled together need K planes on each side with equal channels")
    dims = _row_dims(planes)
    return PairTable(torch.cat([plane_table(p) for p in planes], dim=0), dims[:k], dims[k:])


def sample_plane_pairs(
    planes_a: list[Float[Tensor, "1 c _h _w"]],
    planes_b: list[Float[Tensor, "1 c _h _w"]],
    points: Float[Tensor, "p d"],
    axes_a: list[tuple[int, int]],
    axes_b: list[tuple[int, int]],
    backend: Backend = "auto",
    table: PairTable | None = None,
) -> Float[Tensor, "k p c"]:
    """Products A_k(u_k) * B_k(v_k) of K plane pairs with equal channel count (HexPlane's multiply fusion).

    Equal to ``sample_planes_at(planes_a, ...) * sample_planes_at(planes_b, ...)``; the native backend computes
    both factors and the product in one op (and its backward in one scatter). Without a gradient to compute (grad
    mode off, or planes that do not require it) the native backend runs its forward-only kernel, which keeps
    nothing for a backward; the result is bit-identical.

    Args:
        planes_a, planes_b: K planes each, (1, C, H, W), all with the same C.
        points: (P, D) coordinates in [-1, 1].
        axes_a, axes_b: the two columns of ``points`` each plane reads.
        backend: see the module docstring.
        table: :func:`pair_table` of these planes, built once by a caller that samples them repeatedly (None:
            built here).

    Returns:
        (K, P, C).
    """
    k = len(planes_a)
    if table is None:
        table = pair_table(planes_a, planes_b)
    elif table.dims_a.shape[0] != k or len(planes_b) != k:
        raise ValueError(f"the pair table holds {table.dims_a.shape[0]} pairs, got {k} and {len(planes_b)} planes")
    points = points.to(table.table.dtype)
    if _use_native(backend, table.table.device):
        ax = lambda a: torch.tensor(a, dtype=torch.long)  # noqa: E731
        if not (torch.is_grad_enabled() and table.table.requires_grad):
            return native.load().plane_pair_sample_forward(table.table.contiguous(), points.contiguous(),
                                                           ax(list(axes_a)), table.dims_a, ax(list(axes_b)),
                                                           table.dims_b)
        return native.PlanePairSample.apply(table.table, points, ax(list(axes_a)), table.dims_a, ax(list(axes_b)),
                                            table.dims_b)
    both = _embedding_bag_sample(table.table, torch.cat([table.dims_a, table.dims_b]), points,
                                 list(axes_a) + list(axes_b))
    return both[:k] * both[k:]
