"""The plane-parameterisation interface: how a field's 2-D feature planes are stored and decoded.

A field asks for a list of planes of given shapes (channels, height, width) and samples the decoded planes; it
never sees how they are stored. Today's parameterisations: the dense grid (HexPlane, TensoRF) and DTCWT
coefficients (DaReNeRF). Swapping them is one config field, and nothing else in the pipeline changes.
"""

from __future__ import annotations

import abc
import dataclasses

import torch
from torch import Tensor, nn

from darenerf_plugin.configs.base import InstantiateConfig


@dataclasses.dataclass
class PlaneParamConfig(InstantiateConfig):
    """Base config of plane parameterisations."""

    def size_multiple(self) -> int:
        """Plane heights and widths must be multiples of this (fields round their sizes up to it)."""
        return 1

    def round_size(self, n: int) -> int:
        m = self.size_multiple()
        return max(m, ((n + m - 1) // m) * m)


class PlaneParam(nn.Module, abc.ABC):
    """Owns a list of 2-D planes and decodes them.

    Args:
        config: the parameterisation's config.
        init_planes: the planes at initialisation, each (1, C, H, W); the decoded planes start equal to them
            (a coefficient parameterisation stores their transform).
    """

    def __init__(self, config: PlaneParamConfig, init_planes: list[Tensor]):
        super().__init__()
        self.config = config
        for p in init_planes:
            if p.ndim != 4 or p.shape[0] != 1:
                raise ValueError(f"planes must be (1, C, H, W), got {tuple(p.shape)}")
            m = config.size_multiple()
            if p.shape[-2] % m or p.shape[-1] % m:
                raise ValueError(f"plane size {tuple(p.shape[-2:])} is not a multiple of {m}")
        self._cache_key: tuple | None = None
        self._cache: list[Tensor] | None = None

    @abc.abstractmethod
    def decode(self) -> list[Tensor]:
        """Decode every plane now (differentiably)."""

    @abc.abstractmethod
    def set_planes(self, planes: list[Tensor]) -> None:
        """Replace the stored planes so that they decode to ``planes`` (used by resampling)."""

    def planes(self) -> list[Tensor]:
        """Decoded planes (1, C, H, W).

        Under autograd they are decoded afresh (the model calls this once per training step, never per ray
        chunk). Without gradients the result is cached, keyed by the parameters' identities and version counters,
        so repeated evaluation and rendering decode once, and any optimiser update or resampling invalidates it.
        """
        if torch.is_grad_enabled():
            self._cache = None
            return self.decode()
        key = tuple((id(p), p._version, p.data_ptr()) for p in self.parameters())
        if self._cache is None or key != self._cache_key:
            self._cache = self.decode()
            self._cache_key = key
        return self._cache

    def losses(self) -> dict[str, Tensor]:
        """Weighted losses of the parameterisation itself (e.g. the mask loss), summed into the total."""
        return {}

    def stats(self) -> dict[str, float]:
        """Numbers worth logging (e.g. mask sparsity)."""
        return {}

    def shapes(self) -> list[tuple[int, int, int]]:
        return [tuple(p.shape[1:]) for p in self.planes()]
