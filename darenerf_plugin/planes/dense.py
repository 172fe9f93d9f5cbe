"""Dense planes: each plane is a tensor of texels (HexPlane, TensoRF)."""

from __future__ import annotations

import dataclasses

from torch import Tensor, nn

from darenerf_plugin.configs.base import builds
from darenerf_plugin.planes.base import PlaneParam, PlaneParamConfig, Window


@dataclasses.dataclass
class DensePlaneConfig(PlaneParamConfig):
    """Dense grid of texels (the HexPlane / TensoRF baseline)."""

    def describe(self) -> str:
        return "dense texels"


@builds(DensePlaneConfig)
class DensePlanes(PlaneParam):
    def __init__(self, config: DensePlaneConfig, init_planes: list[Tensor]):
        super().__init__(config, init_planes)
        self.texels = nn.ParameterList([nn.Parameter(p.detach().clone()) for p in init_planes])

    def decode(self) -> list[Tensor]:
        return list(self.texels)

    def set_planes(self, planes: list[Tensor], windows: list[Window] | None = None) -> None:
        self.texels = nn.ParameterList([nn.Parameter(p.detach().clone().contiguous()) for p in planes])
