"""Rendered outputs beyond colour: depth (turbo colour map + raw values) and accumulated opacity.

Depth is nerfstudio's "expected" depth, sum(w z) / sum(w): the ray distance in world units where the ray
gathers opacity (0 where it gathers none). In NDC scenes samples are placed in NDC t in [0, 1]; the raw depth is
converted to the z-depth of the normalised world, 1 / (1 - t) (the NDC warp with near plane 1: z_ndc = 1 + 2 / z),
so depth maps of forward-facing captures are metric in the scene's (normalised) units too.

The colour map is legend-free turbo over a fixed range per video (the 1st-99th percentiles of the first frame's
depth where it is opaque), so a frame's colours mean the same depth as its neighbours'.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import torch

from darenerf_plugin.utils.io import atomic_write

OutputName = Literal["rgb", "depth", "accumulation"]
DepthFormat = Literal["npy", "png16"]


def expected_depth(depth: torch.Tensor, acc: torch.Tensor, ndc: bool) -> torch.Tensor:
    """sum(w z) / sum(w) from the renderer's unnormalised depth; NDC t turned into z-depth (see module doc)."""
    d = torch.where(acc > 1e-6, depth / acc.clamp(min=1e-6), torch.zeros_like(depth))
    if ndc:
        d = torch.where(acc > 1e-6, 1.0 / (1.0 - d.clamp(max=1 - 1e-6)), torch.zeros_like(d))
    return d


def depth_range(depth: np.ndarray, acc: np.ndarray) -> tuple[float, float]:
    """1st-99th percentile of the depth where acc > 0.5 (all pixels if none is); a flat map gets a unit range."""
    sel = depth[acc > 0.5]
    if sel.size == 0:
        sel = depth.reshape(-1)
    lo, hi = (float(v) for v in np.percentile(sel, [1, 99]))
    if not hi > lo:
        hi = lo + 1.0
    return lo, hi


def turbo(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """uint8 RGB (H, W, 3) of ``values`` mapped through matplotlib's turbo over [lo, hi]."""
    from matplotlib import colormaps

    x = np.clip((values - lo) / (hi - lo), 0.0, 1.0)
    return (colormaps["turbo"](x)[..., :3] * 255 + 0.5).astype(np.uint8)


def grey(values: np.ndarray) -> np.ndarray:
    """uint8 RGB of values in [0, 1]."""
    g = (np.clip(values, 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=-1)


def save_raw_depth(path_stem: Path, depth: np.ndarray, fmt: DepthFormat, png_scale: float) -> Path:
    """Raw depth: float32 ``.npy``, or 16-bit PNG holding round(depth * png_scale) (clipped to 65535; 1000 per
    unit is the TUM RGB-D convention for metres)."""
    # written like the colour PNGs: a render interrupted mid-file leaves the previous file or none, never a torn one
    if fmt == "npy":
        out = path_stem.with_suffix(".npy")
        atomic_write(out, lambda fh: np.save(fh, depth.astype(np.float32)))
        return out
    import imageio.v3 as iio

    out = path_stem.with_suffix(".png")
    png = np.clip(np.round(depth * png_scale), 0, 65535).astype(np.uint16)
    atomic_write(out, lambda fh: iio.imwrite(fh, png, extension=".png"))
    return out


def panel(rgb: np.ndarray, depth_rgb: np.ndarray, gt: np.ndarray | None) -> np.ndarray:
    """rgb | depth | error (|prediction - ground truth| averaged over channels, x4 for visibility) as one uint8
    image (TensorBoard's test view)."""
    parts = [rgb, depth_rgb]
    if gt is not None:
        err = np.abs(rgb.astype(np.float32) - gt.astype(np.float32)).mean(-1) / 255.0
        parts.append(grey(err * 4.0))
    return np.concatenate(parts, axis=1)
