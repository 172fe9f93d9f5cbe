"""Ray batches passed from the datamanager to the model."""

import dataclasses

import torch
from jaxtyping import Float
from torch import Tensor


@dataclasses.dataclass
class RayBatch:
    """R rays and their targets.

    Attributes:
        origins: (R, 3) world-space origins (NDC-space for NDC scenes).
        dirs: (R, 3) directions; unit length in world space, unnormalised in NDC (t in [0, 1] spans the frustum).
        times: (R,) times in [0, 1] for dynamic scenes, else None.
        rgb: (R, 3) target colours in [0, 1], already composited on ``background`` when images carry alpha.
        background: (R, 3) background colour to composite the rendering on, or None (no compositing).
    """

    origins: Float[Tensor, "r 3"]
    dirs: Float[Tensor, "r 3"]
    times: Float[Tensor, " r"] | None = None
    rgb: Float[Tensor, "r 3"] | None = None
    background: Float[Tensor, "r 3"] | None = None

    def __len__(self) -> int:
        return self.origins.shape[0]

    def to(self, device: torch.device | str) -> "RayBatch":
        return RayBatch(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device))
                           for f in dataclasses.fields(self)})

    def slice(self, start: int, stop: int) -> "RayBatch":
        return RayBatch(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[start:stop])
                           for f in dataclasses.fields(self)})
