"""Rendering one view for the viewer: the camera of a browser view, an image rendered in chunks (so rendering can
be interleaved with training steps), and the colouring of rgb / depth / accumulation."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.datamanager import DataManager
from darenerf_plugin.models.base import Model

OUTPUTS = ("rgb", "depth", "accumulation")
# rays whose accumulated opacity is below this show no depth (nothing there to have a depth)
MIN_DEPTH_ACCUMULATION = 0.01


@dataclasses.dataclass(frozen=True)
class ViewRequest:
    """What a browser wants to see.

    Attributes:
        c2w: (4, 4) OpenGL camera-to-world.
        fov: vertical field of view in radians.
        aspect: width / height of the browser's canvas.
        time: time in [0, 1] (ignored for static scenes).
        output: one of :data:`OUTPUTS`.
    """

    c2w: np.ndarray
    fov: float
    aspect: float
    time: float = 0.0
    output: str = "rgb"


def image_size(aspect: float, pixels: float, max_side: int, min_side: int = 16) -> tuple[int, int]:
    """(height, width) with about ``pixels`` pixels at ``aspect``, the long side in [min_side, max_side]
    (``pixels`` = inf: the long side is ``max_side``)."""
    if math.isinf(pixels):
        return (max(1, round(max_side / aspect)), max_side) if aspect >= 1 else (max_side, max(1, round(max_side * aspect)))
    w = math.sqrt(max(pixels, 1.0) * aspect)
    h = w / aspect
    scale = 1.0
    if max(w, h) > max_side:
        scale = max_side / max(w, h)
    elif max(w, h) < min_side:
        scale = min_side / max(w, h)
    return max(1, round(h * scale)), max(1, round(w * scale))


def view_cameras(req: ViewRequest, height: int, width: int, dynamic: bool) -> Cameras:
    """A one-camera batch for ``req`` at ``height`` x ``width`` (centred pinhole, the request's vertical fov)."""
    f = 0.5 * height / math.tan(0.5 * req.fov)
    one = lambda v: torch.tensor([float(v)], dtype=torch.float32)  # noqa: E731
    return Cameras(c2w=torch.from_numpy(np.ascontiguousarray(req.c2w[:3, :4])).float()[None], fx=one(f), fy=one(f),
                   cx=one(width / 2), cy=one(height / 2), width=torch.tensor([width]), height=torch.tensor([height]),
                   times=one(req.time) if dynamic else None)


_TURBO: np.ndarray | None = None


def _turbo() -> np.ndarray:
    global _TURBO
    if _TURBO is None:
        from matplotlib import colormaps

        _TURBO = (colormaps["turbo"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)
    return _TURBO


def colorize(outputs: dict[str, torch.Tensor], output: str, height: int, width: int) -> np.ndarray:
    """uint8 (H, W, 3) image of one render output.

    rgb as rendered; accumulation in grey; depth (the expected depth divided by the accumulation, i.e. the mean
    depth of what the ray hits, as nerfstudio's expected depth) through the turbo colour map between its 2nd and
    98th percentiles, black where the ray hits nothing.
    """
    if output == "rgb":
        img = outputs["rgb"].view(height, width, 3).clamp(0, 1)
        return (img.cpu().numpy() * 255 + 0.5).astype(np.uint8)
    acc = outputs["accumulation"].view(height, width).float().cpu()
    if output == "accumulation":
        g = (acc.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
        return np.repeat(g[..., None], 3, axis=-1)
    if output != "depth":
        raise ValueError(f"unknown output {output!r}; choose from {', '.join(OUTPUTS)}")
    depth = outputs["depth"].view(height, width).float().cpu()
    hit = acc > MIN_DEPTH_ACCUMULATION
    img = np.zeros((height, width, 3), np.uint8)
    if bool(hit.any()):
        d = depth[hit] / acc[hit]
        lo, hi = torch.quantile(d, torch.tensor([0.02, 0.98])).tolist() if d.numel() > 1 else (float(d), float(d))
        v = ((d - lo) / max(hi - lo, 1e-8)).clamp(0, 1)
        img[hit.numpy()] = _turbo()[(v * 255).round().long().numpy()]
    return img


class RenderJob:
    """One image of one view, rendered a chunk of rays at a time.

    Args:
        model: the model (rendered without gradients and without sample jitter).
        datamanager: makes the rays with the run's conventions (NDC warp, background colour).
        req: the view.
        height, width: image size.
        dynamic: the scene has times.
        key: what the job is for (the caller's bookkeeping, e.g. client, view version and level).
    """

    def __init__(self, model: Model, datamanager: DataManager, req: ViewRequest, height: int, width: int,
                 dynamic: bool, key: Any = None):
        self.model = model
        self.req = req
        self.height, self.width = height, width
        self.key = key
        self.batch = datamanager.rays_for_camera(view_cameras(req, height, width, dynamic), height, width,
                                                 datamanager.train)
        self.done_rays = 0
        self.parts: dict[str, list[torch.Tensor]] = {}

    @property
    def total_rays(self) -> int:
        return self.height * self.width

    @property
    def finished(self) -> bool:
        return self.done_rays >= self.total_rays

    @torch.no_grad()
    def step(self, n_rays: int, state: Any = None) -> None:
        """Render the next ``n_rays`` rays (``state``: from ``Model.render_state``, shared across chunks)."""
        part = self.batch.slice(self.done_rays, min(self.done_rays + max(1, n_rays), self.total_rays))
        was_training = self.model.training
        self.model.eval()
        try:
            out = self.model(part, jitter=False, state=state) if state is not None else self.model(part, jitter=False)
        finally:
            self.model.train(was_training)
        for k in OUTPUTS:
            if k in out:
                self.parts.setdefault(k, []).append(out[k].detach())
        self.done_rays += len(part)

    def image(self) -> np.ndarray:
        """The finished image of the requested output (rgb when the model has no such output)."""
        outs = {k: torch.cat(v) for k, v in self.parts.items()}
        output = self.req.output if all(k in outs for k in _needs(self.req.output)) else "rgb"
        return colorize(outs, output, self.height, self.width)


def _needs(output: str) -> tuple[str, ...]:
    return {"rgb": ("rgb",), "accumulation": ("accumulation",), "depth": ("depth", "accumulation")}[output]
