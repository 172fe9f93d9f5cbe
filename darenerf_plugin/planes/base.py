"""The plane-parameterisation interface: how a field's 2-D feature planes are stored and decoded.

A field asks for a list of planes of given shapes (channels, height, width) and samples the decoded planes; it
never sees how they are stored. Today's parameterisations: the dense grid (HexPlane, TensoRF) and DTCWT
coefficients (DaReNeRF). Swapping them is one config field, and nothing else in the pipeline changes.
"""

from __future__ import annotations

import abc
import dataclasses

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from darenerf_plugin.configs.base import InstantiateConfig

Window = tuple[tuple[float, float], tuple[float, float]]
"""The part of an old plane a resampled plane covers: ((x0, x1), (y0, y1)) in the old plane's normalised
coordinates (width, then height; [-1, 1] is the whole plane, align_corners=True)."""


def resample_plane(plane: Tensor, xs: Tensor, ys: Tensor) -> Tensor:
    """Sample a (1, C, H, W) plane on the grid xs (new width positions) x ys (new height positions), both in the
    plane's normalised coordinates; with xs, ys = linspace(-1, 1) this is F.interpolate(align_corners=True)."""
    gy, gx = torch.meshgrid(ys.to(plane), xs.to(plane), indexing="ij")
    grid = torch.stack([gx, gy], -1)[None]
    return F.grid_sample(plane, grid, mode="bilinear", padding_mode="border", align_corners=True)


def resample_window(plane: Tensor, height: int, width: int, window: Window | None) -> Tensor:
    """``plane`` (1, C, H, W) resampled to (1, C, height, width) over ``window`` (None: the whole plane)."""
    (x0, x1), (y0, y1) = window if window is not None else ((-1.0, 1.0), (-1.0, 1.0))
    return resample_plane(plane, torch.linspace(x0, x1, width), torch.linspace(y0, y1, height))


@dataclasses.dataclass
class PlaneParamConfig(InstantiateConfig):
    """Base config of plane parameterisations."""

    def size_multiple(self) -> int:
        """Plane heights and widths must be multiples of this (fields round their sizes up to it)."""
        return 1

    def describe(self) -> str:
        """One line on this parameterisation for the run's component list (default: its settings)."""
        return ", ".join(f"{f.name}={getattr(self, f.name)}" for f in dataclasses.fields(self))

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
    def set_planes(self, planes: list[Tensor], windows: list[Window] | None = None) -> None:
        """Replace the stored planes so that they decode to ``planes`` (used by resampling). ``windows[i]`` says
        which part of the old plane ``i`` the new one covers (None: all of it), so that state a parameterisation
        keeps besides the planes (DaReNeRF-S's mask logits) can be carried over the same way."""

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

    def lowpass_parameters(self) -> list[nn.Parameter]:
        """Parameters that hold wavelet lowpass coefficients (the optimiser's ``grid_lowpass`` group, see
        ``--optim.lowpass-lr-scale``); none for parameterisations without a lowpass."""
        return []

    def highpass_parameters(self) -> list[nn.Parameter]:
        """Parameters that hold wavelet highpass (oriented subband) coefficients (the optimiser's ``grid_highpass``
        group, see ``--optim.highpass-lr-scale``); none for parameterisations without them."""
        return []

    def training_only_parameters(self) -> list[nn.Parameter]:
        """Parameters that only training needs and the finished model does not hold (DaReNeRF-S's mask logits,
        which the exported file replaces by one bit per coefficient): left out of the dense model size."""
        return []

    def tv_maps(self, index: int, decoded: Tensor) -> list[Tensor]:
        """The maps the field's total-variation loss acts on for plane ``index``, whose decoded form is
        ``decoded`` (default: the decoded plane itself, HexPlane's TV)."""
        return [decoded]

    def losses(self) -> dict[str, Tensor]:
        """Weighted losses of the parameterisation itself (e.g. the mask loss), summed into the total."""
        return {}

    def stats(self) -> dict[str, float]:
        """Numbers worth logging (e.g. mask sparsity)."""
        return {}
