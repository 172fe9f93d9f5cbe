"""DaRe planes (DaReNeRF): each plane is stored as dual-tree complex wavelet coefficients and decoded by the
inverse DTCWT every step.

Per plane and level j (J levels, supplementary D.2 uses J = 1): a lowpass map (1, C, H / 2^(J-1), W / 2^(J-1))
and a highpass tensor (1, C, 6, H_j, W_j, 2) holding the 6 oriented complex subbands (15, 45, 75, 105, 135, 165
degrees = +-15, +-45, +-75; real and imaginary). The decoded plane is ``dtcwt_inverse(lowpass, highpasses)``, and
everything downstream (sampling, fusion, TV) is HexPlane's / TensoRF's on the decoded plane.

* Initialisation stores the forward transform of the baseline's initial plane, so the first decoded plane equals
  the baseline's (perfect reconstruction).
* Sizes: the field rounds plane sizes up to multiples of 2^J (:meth:`DarePlaneConfig.size_multiple`), so the
  transform never pads.
* Resampling (coarse-to-fine upsampling, box shrinking) happens in the wavelet domain: decode, resize, encode.
* DaReNeRF-S (``masks=True``): one real logit per coefficient (lowpass too, unless ``mask_lowpass=False``),
  initialised to +1 (kept; MWN's init), applied as a straight-through hard mask; loss ``mask_weight * sum(logits)``.
  When the planes are resampled the mask logits are carried over, resampled over the same window as their
  coefficients (a reset to +1 would undo all pruning at every upsampling).
* The filter taps are module-level constants cached per dtype/device, not buffers: checkpoints hold only the
  coefficients (and masks), and a run never depends on filters stored in an old file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Literal

import torch
from torch import Tensor, nn

from darenerf_plugin.configs.base import builds
from darenerf_plugin.configs.checks import at_least
from darenerf_plugin.planes.base import PlaneParam, PlaneParamConfig, Window, resample_window
from darenerf_plugin.planes.masks import kept_count, kept_fraction, mask_loss, straight_through_mask
from darenerf_plugin.wavelets import Biort, QShift, dtcwt_forward, dtcwt_inverse


@dataclasses.dataclass
class DarePlaneConfig(PlaneParamConfig):
    """DTCWT coefficients (lowpass + 6 oriented complex subbands), decoded by the inverse DTCWT (DaReNeRF)."""

    levels: int = 1
    """Wavelet levels J (supplementary D.2 / table S7: 1; more levels cost time and size for no clear gain)."""
    biort: Biort = "near_sym_a"
    """Level-1 biorthogonal filters (the paper's wavelet-function ablation): near_sym_a, near_sym_b, antonini,
    legall."""
    qshift: QShift = "qshift_a"
    """Q-shift filters of levels >= 2 (unused when levels = 1)."""
    masks: bool = False
    """DaReNeRF-S: learn straight-through binary masks on the coefficients."""
    mask_weight: float = 1e-11
    """lambda_m of the mask loss lambda_m * sum(logits) (supplementary E.1: 1e-11 for dynamic scenes; table S6
    sweeps 1e-10 ... 2.5e-11 on static scenes)."""
    mask_lowpass: bool = True
    """Mask the lowpass (approximation) coefficients too, not only the 12 wavelet maps."""
    mask_init: float = 1.0
    """Initial mask logit (> 0 keeps everything; sigmoid(1) = 0.73 as in MWN)."""
    highpass_l1: float = 0.0
    """Weight of an L1 penalty on the oriented subbands, ``highpass_l1 * sum |h|`` over the 12 maps of every plane
    and level (a sum like the mask loss, so the per-coefficient pull is the weight itself at any grid size).
    Wavelet shrinkage: a subband coefficient that the rays do not support consistently is pulled to zero, and the
    plane keeps its lowpass there. Not in the paper (0 = off, its setting)."""
    tv_on: Literal["planes", "coefficients"] = "planes"
    """What the field's TV loss smooths. planes: the decoded planes, HexPlane's TV on what is sampled. coefficients:
    the stored coefficient maps themselves (for DaReNeRF-S the stored values, not the masked ones): the TV of a
    plane's lowpass maps plus the TV of its 12 oriented subband maps per channel, for each level (each a mean over
    its elements, as HexPlane's TV is over a plane's channels). The paper's "TV on the direction-aware
    representation" (eq. 6) can be read either way; on the decoded planes, TV's high-frequency gradient reaches the
    lowpass only through the synthesis lowpass filter, so it lands mostly on the subbands and barely smooths the
    lowpass map. The quick video presets use coefficients (at ten times the paper's weights), the quick LLFF presets
    coefficients (at TensoRF's weights), every other preset planes."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """A negative weight would reward keeping every coefficient, or growing the subbands. Levels: 1 to 6 (each
        level halves the maps again and the field rounds plane sizes to multiples of 2^levels; table S7 measures
        1-3). Checked here, with the other flags, so a bad value is the CLI's one-line error."""
        if not 1 <= self.levels <= 6:
            yield "levels", f"must be in 1..6, got {self.levels}"
        yield from at_least("mask_weight", self.mask_weight, 0.0)
        yield from at_least("highpass_l1", self.highpass_l1, 0.0)

    def size_multiple(self) -> int:
        return 2 ** self.levels

    def inert_fields(self) -> tuple[str, ...]:
        """Without masks the mask settings change nothing; with one level the q-shift filters are never used."""
        out = () if self.masks else ("mask_weight", "mask_lowpass", "mask_init")
        return out + (("qshift",) if self.levels == 1 else ())


@builds(DarePlaneConfig)
class DarePlanes(PlaneParam):
    config: DarePlaneConfig

    def __init__(self, config: DarePlaneConfig, init_planes: list[Tensor]):
        super().__init__(config, init_planes)
        self._encode(init_planes)

    # ------------------------------------------------------------------------------------------- storage
    def _encode(self, planes: list[Tensor]) -> None:
        cfg = self.config
        low, high = [], []
        with torch.no_grad():
            for p in planes:
                lo, hs = dtcwt_forward(p.detach(), levels=cfg.levels, biort=cfg.biort, qshift=cfg.qshift)
                low.append(nn.Parameter(lo.contiguous()))
                high.append(nn.ParameterList([nn.Parameter(h.contiguous()) for h in hs]))
        self.lowpass = nn.ParameterList(low)
        self.highpass = nn.ModuleList(high)
        if cfg.masks:
            init = lambda t: nn.Parameter(torch.full_like(t, cfg.mask_init))  # noqa: E731
            self.lowpass_mask = nn.ParameterList([init(t) for t in low]) if cfg.mask_lowpass else None
            self.highpass_mask = nn.ModuleList([nn.ParameterList([init(h) for h in hs]) for hs in high])
        else:
            self.lowpass_mask = None
            self.highpass_mask = None

    def coefficients(self, i: int) -> tuple[Tensor, list[Tensor]]:
        """Plane ``i``'s (masked) lowpass and highpasses, as the inverse transform consumes them."""
        lo = self.lowpass[i]
        hs = list(self.highpass[i])
        if self.lowpass_mask is not None:
            lo = straight_through_mask(lo, self.lowpass_mask[i])
        if self.highpass_mask is not None:
            hs = [straight_through_mask(h, m) for h, m in zip(hs, self.highpass_mask[i])]
        return lo, hs

    def decode(self) -> list[Tensor]:
        cfg = self.config
        out = []
        for i in range(len(self.lowpass)):
            lo, hs = self.coefficients(i)
            out.append(dtcwt_inverse(lo, hs, biort=cfg.biort, qshift=cfg.qshift))
        return out

    def set_planes(self, planes: list[Tensor], windows: list[Window] | None = None) -> None:
        old = [m.detach().clone() for m in self.mask_logits()]
        self._encode(planes)
        if old:
            # Carry the mask logits over (rather than re-initialising them to +1): a reset
            # would undo all pruning at every upsampling, and the short runs of the quick preset would end with
            # nothing pruned. Each logit map is resampled over the same window as its plane.
            wins = windows if windows is not None else [None] * len(self.lowpass)
            with torch.no_grad():
                for new, prev, win in zip(self.mask_logits(), old, self._mask_windows(wins)):
                    new.copy_(_resample_logits(prev, new.shape, win))

    # ------------------------------------------------------------------------------------------- masks
    def _mask_windows(self, windows: list[Window | None]) -> list[Window | None]:
        """The window of each tensor of mask_logits(), in its order (lowpass masks, then highpass per plane)."""
        out: list[Window | None] = []
        if self.lowpass_mask is not None:
            out += list(windows)
        if self.highpass_mask is not None:
            out += [w for w, ms in zip(windows, self.highpass_mask) for _ in ms]
        return out

    def mask_logits(self) -> list[Tensor]:
        out: list[Tensor] = []
        if self.lowpass_mask is not None:
            out += list(self.lowpass_mask)
        if self.highpass_mask is not None:
            out += [m for ms in self.highpass_mask for m in ms]
        return out

    def training_only_parameters(self) -> list[nn.Parameter]:
        return self.mask_logits()  # type: ignore[return-value]

    def lowpass_parameters(self) -> list[nn.Parameter]:
        return list(self.lowpass)

    def highpass_parameters(self) -> list[nn.Parameter]:
        return [h for hs in self.highpass for h in hs]

    def tv_maps(self, index: int, decoded: Tensor) -> list[Tensor]:
        if self.config.tv_on == "planes":
            return [decoded]
        # the stored maps, not the masked ones: with DaReNeRF-S's straight-through masks, TV on the masked maps
        # pulls the logits of kept coefficients beside pruned ones down, pruning for smoothness rather than for
        # the data. The subbands in their (1, C, 6, h, w, 2) layout: total_variation takes every real and
        # imaginary part of every orientation as its own map.
        return [self.lowpass[index]] + list(self.highpass[index])

    def losses(self) -> dict[str, Tensor]:
        out: dict[str, Tensor] = {}
        if self.config.masks:
            out["mask"] = self.config.mask_weight * mask_loss(self.mask_logits())
        if self.config.highpass_l1 > 0:
            # on the stored coefficients, not the masked ones: a pruned coefficient still shrinks, so a logit
            # that comes back above 0 does not bring back a stale value
            out["highpass_l1"] = self.config.highpass_l1 * sum(h.abs().sum() for h in self.highpass_parameters())
        return out

    def stats(self) -> dict[str, float]:
        if not self.config.masks:
            return {}
        return {"mask_kept_fraction": kept_fraction(self.mask_logits())}

    def kept_count(self) -> int:
        """Coefficients the hard masks keep (0 without masks)."""
        return kept_count(self.mask_logits())

    def num_coefficients(self) -> int:
        return sum(p.numel() for p in self.lowpass) + sum(h.numel() for hs in self.highpass for h in hs)


def _resample_logits(logits: Tensor, shape: torch.Size, window: Window | None) -> Tensor:
    """Mask logits (1, C, H, W) or highpass-shaped (1, C, 6, H, W, 2) resampled to ``shape`` over ``window``."""
    if logits.dim() == 4:
        return resample_window(logits, shape[-2], shape[-1], window)
    n, c, o, h, w, r = logits.shape
    flat = logits.permute(0, 1, 2, 5, 3, 4).reshape(n, c * o * r, h, w)
    out = resample_window(flat, shape[3], shape[4], window)
    return out.reshape(n, c, o, r, shape[3], shape[4]).permute(0, 1, 2, 4, 5, 3)
