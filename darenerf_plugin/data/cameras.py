"""Camera batches (camera-to-world in OpenGL axes, pinhole intrinsics, optional distortion and times)."""

import dataclasses

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor


@dataclasses.dataclass
class Cameras:
    """A batch of N cameras.

    Conventions (as nerfstudio and NeRF-synthetic): camera axes are OpenGL (+x right, +y up, looks down -z);
    ``c2w`` maps camera to world. Pixel (col u, row v) covers [u, u+1) x [v, v+1); rays go through pixel centres.

    Attributes:
        c2w: (N, 3, 4) camera-to-world.
        fx, fy, cx, cy: (N,) intrinsics in pixels of the image resolution in use.
        width, height: (N,) image size in pixels.
        times: (N,) times in [0, 1] for dynamic scenes, else None.
        distortion: (N, 4) OpenCV (k1, k2, p1, p2) for distorted captures, else None (pinhole); for fisheye
            cameras the OpenCV fisheye coefficients (k1, k2, k3, k4).
        fisheye: (N,) bool, True for OpenCV fisheye (equidistant) cameras, else None (all perspective).
    """

    c2w: Float[Tensor, "n 3 4"]
    fx: Float[Tensor, " n"]
    fy: Float[Tensor, " n"]
    cx: Float[Tensor, " n"]
    cy: Float[Tensor, " n"]
    width: Int[Tensor, " n"]
    height: Int[Tensor, " n"]
    times: Float[Tensor, " n"] | None = None
    distortion: Float[Tensor, "n 4"] | None = None
    fisheye: Bool[Tensor, " n"] | None = None

    def __post_init__(self) -> None:
        n = self.c2w.shape[0]
        if self.c2w.shape != (n, 3, 4):
            raise ValueError(f"c2w must be (N, 3, 4), got {tuple(self.c2w.shape)}")
        for name in ("fx", "fy", "cx", "cy", "width", "height"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must be ({n},), got {tuple(getattr(self, name).shape)}")
        if self.times is not None and self.times.shape != (n,):
            raise ValueError(f"times must be ({n},), got {tuple(self.times.shape)}")
        if self.distortion is not None and self.distortion.shape != (n, 4):
            raise ValueError(f"distortion must be ({n}, 4), got {tuple(self.distortion.shape)}")
        if self.fisheye is not None and (self.fisheye.shape != (n,) or self.distortion is None):
            raise ValueError(f"fisheye must be ({n},) and comes with distortion coefficients")

    def __len__(self) -> int:
        return self.c2w.shape[0]

    def __getitem__(self, idx: int | slice | Tensor) -> "Cameras":
        if isinstance(idx, int):
            idx = slice(idx, idx + 1)
        sel = lambda t: None if t is None else t[idx]  # noqa: E731
        return Cameras(
            c2w=self.c2w[idx], fx=self.fx[idx], fy=self.fy[idx], cx=self.cx[idx], cy=self.cy[idx],
            width=self.width[idx], height=self.height[idx], times=sel(self.times), distortion=sel(self.distortion),
            fisheye=sel(self.fisheye),
        )

    def to(self, device: torch.device | str) -> "Cameras":
        return Cameras(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device))
                          for f in dataclasses.fields(self)})

    @staticmethod
    def from_fov(c2w: Tensor, width: int, height: int, camera_angle_x: float, times: Tensor | None = None) -> "Cameras":
        """Pinhole cameras with a horizontal field of view (NeRF-synthetic): f = W / (2 tan(fov/2)), centred."""
        n = c2w.shape[0]
        focal = 0.5 * width / torch.tan(torch.tensor(0.5 * camera_angle_x, dtype=torch.float64))
        full = lambda v: torch.full((n,), float(v), dtype=torch.float32)  # noqa: E731
        return Cameras(
            c2w=c2w.float(), fx=full(focal), fy=full(focal), cx=full(width / 2), cy=full(height / 2),
            width=torch.full((n,), width, dtype=torch.int64), height=torch.full((n,), height, dtype=torch.int64),
            times=None if times is None else times.float(),
        )

    def scaled(self, factor: int | float) -> "Cameras":
        """The same cameras for images resized by ``1 / factor`` (downscale by ``factor``)."""
        w = torch.div(self.width, factor, rounding_mode="floor").to(torch.int64)
        h = torch.div(self.height, factor, rounding_mode="floor").to(torch.int64)
        sx = w.float() / self.width.float()
        sy = h.float() / self.height.float()
        return dataclasses.replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy, width=w, height=h)
