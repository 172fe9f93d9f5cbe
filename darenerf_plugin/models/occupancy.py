"""The occupancy (alpha) grid: a coarse boolean voxel grid that lets the sampler skip empty space.

Following TensoRF's ``updateAlphaMask`` and HexPlane's emptiness voxels: evaluate the density at every voxel centre
(for dynamic scenes, the maximum over several times), convert to opacity with the sampling step, dilate with a
3x3x3 max-pool and threshold. An update that would leave the grid empty is refused (TensoRF crashes there,
apchenstu/TensoRF#60): the previous grid is kept.
"""

from collections.abc import Callable

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float
from torch import Tensor, nn

from darenerf_plugin.kernels import native


class OccupancyGrid(nn.Module):
    """Boolean (X, Y, Z) grid over the normalised box [-1, 1]^3; all-occupied until the first update."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("grid", torch.ones(1, 1, 1, dtype=torch.bool))
        self.register_buffer("updates", torch.tensor(0, dtype=torch.long))

    @property
    def active(self) -> bool:
        return int(self.updates) > 0

    def query(self, x: Float[Tensor, "... 3"], valid: Bool[Tensor, "..."] | None = None) -> Bool[Tensor, "..."]:
        """Occupancy of normalised points: the nearest grid node (nodes sit at linspace(-1, 1, n) per axis, as
        TensoRF's align_corners alpha volume); points outside the box are unoccupied. ``valid``: also require it
        (``valid & query(x)``, in the same pass).

        On CPU the compiled kernel (kernels/occupancy_cpu.cpp) answers in one pass over the points; elsewhere, or
        without a compiler, :meth:`query_reference`, its bit-identical twin."""
        if not self.active:
            return torch.ones(x.shape[:-1], dtype=torch.bool, device=x.device) if valid is None else valid
        if x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64) and native.available():
            pts = x.reshape(-1, 3).contiguous()
            v = valid.reshape(-1).contiguous() if valid is not None else torch.empty(0, dtype=torch.bool)
            return native.load().occupancy_query(self.grid.contiguous(), pts, v).view(x.shape[:-1])
        occupied = self.query_reference(x)
        return occupied if valid is None else valid & occupied

    def query_reference(self, x: Float[Tensor, "... 3"]) -> Bool[Tensor, "..."]:
        """The pure-PyTorch lookup of an updated grid (the reference twin of the compiled kernel)."""
        res = torch.tensor(self.grid.shape, device=x.device)
        inside = (x >= -1).all(-1) & (x <= 1).all(-1)
        idx = ((x + 1) * 0.5 * (res - 1)).round().long()
        idx = torch.minimum(idx.clamp(min=0), res - 1)
        return self.grid[idx[..., 0], idx[..., 1], idx[..., 2]] & inside

    @torch.no_grad()
    def update(
        self,
        density_fn: Callable[[Tensor, Tensor | None], Tensor],
        reso: tuple[int, int, int],
        step: float,
        distance_scale: float,
        threshold: float,
        times: Tensor | None,
        chunk: int = 65536,
    ) -> bool:
        """Recompute the grid.

        Args:
            density_fn: ``(x (P, 3) normalised, t (P, 1) or None) -> sigma (P,)``.
            reso: voxel resolution (X, Y, Z).
            step: sampling step in world units (alpha = 1 - exp(-sigma * step * distance_scale)).
            distance_scale: TensoRF's distance scale.
            threshold: opacity above which a voxel is occupied.
            times: times in [-1, 1] to take the maximum over (dynamic scenes), or None.

        Returns:
            True if the grid was replaced; False if it would have been empty (the old grid is kept).
        """
        device = self.grid.device
        axes = [torch.linspace(-1, 1, n, device=device) for n in reso]
        pts = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        sigma = torch.zeros(pts.shape[0], device=device)
        for s in range(0, pts.shape[0], chunk):
            p = pts[s: s + chunk]
            if times is None:
                sigma[s: s + chunk] = density_fn(p, None)
            else:
                best = torch.zeros(p.shape[0], device=device)
                for t in times.tolist():
                    best = torch.maximum(best, density_fn(p, torch.full((p.shape[0], 1), t, device=device)))
                sigma[s: s + chunk] = best
        alpha = -torch.expm1(-sigma * step * distance_scale).view(1, 1, *reso)
        alpha = F.max_pool3d(alpha, kernel_size=3, padding=1, stride=1)[0, 0]
        grid = alpha > threshold
        if not bool(grid.any()):
            return False
        self.grid = grid
        self.updates += 1
        return True

    def occupied_bounds(self) -> Tensor | None:
        """(2, 3) normalised bounds of the occupied voxels (voxel centres), or None before the first update."""
        if not self.active:
            return None
        res = torch.tensor(self.grid.shape, device=self.grid.device, dtype=torch.float32)
        idx = self.grid.nonzero().float()
        pos = idx / (res - 1).clamp(min=1) * 2 - 1
        return torch.stack([pos.amin(0), pos.amax(0)])
