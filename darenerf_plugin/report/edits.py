"""Config edits: the small, typed changes an ablation variant makes to a method's config.

Each edit is a frozen dataclass with ``apply(cfg)`` (mutates a :class:`TrainConfig` in place) and ``describe()``
(the dotted field it sets, for the report). No strings are evaluated: a variant is a method name plus a tuple of
these objects, and the report JSON records ``describe()`` and ``as_dict()`` of each so a reader can see exactly
what differed.

An edit that does not fit the config (a wavelet edit on dense planes) raises :class:`ConfigError` naming it,
instead of silently doing nothing.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, get_args

from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.wavelets import Biort


class ConfigEdit(Protocol):
    def apply(self, cfg: TrainConfig) -> None: ...

    def describe(self) -> str: ...


def _dare_planes(cfg: TrainConfig, edit: str) -> DarePlaneConfig:
    field = getattr(cfg.model, "field", None)
    planes = getattr(field, "planes", None)
    if not isinstance(planes, DarePlaneConfig):
        raise ConfigError(f"{edit} needs DTCWT planes (DaReNeRF / DaReNeRF-S), but {cfg.method_name} uses "
                          f"{type(planes).__name__}")
    return planes


def _set_planes(cfg: TrainConfig, planes: DarePlaneConfig) -> None:
    cfg.model.field.planes = planes  # type: ignore[attr-defined]


@dataclasses.dataclass(frozen=True)
class SetWaveletLevels:
    """``model.field.planes.levels = levels`` (supplementary table S7: 1, 2, 3)."""

    levels: int

    def apply(self, cfg: TrainConfig) -> None:
        if not 1 <= self.levels <= 6:
            raise ConfigError(f"wavelet levels must be in 1..6, got {self.levels}")
        _set_planes(cfg, dataclasses.replace(_dare_planes(cfg, "SetWaveletLevels"), levels=self.levels))

    def describe(self) -> str:
        return f"model.field.planes.levels = {self.levels}"


@dataclasses.dataclass(frozen=True)
class SetBiort:
    """``model.field.planes.biort = biort`` (the level-1 filter ablation)."""

    biort: str

    def apply(self, cfg: TrainConfig) -> None:
        if self.biort not in get_args(Biort):
            raise ConfigError(f"unknown level-1 filter {self.biort!r}; choose from {', '.join(get_args(Biort))}")
        _set_planes(cfg, dataclasses.replace(_dare_planes(cfg, "SetBiort"), biort=self.biort))  # type: ignore[arg-type]

    def describe(self) -> str:
        return f"model.field.planes.biort = {self.biort}"


@dataclasses.dataclass(frozen=True)
class SetMaskWeight:
    """``model.field.planes.masks = True`` and ``mask_weight = weight`` (table S6's lambda_m sweep). Weight 0 keeps
    the masks (they still train through the photometric loss) but removes the sparsity pressure."""

    weight: float

    def apply(self, cfg: TrainConfig) -> None:
        if self.weight < 0:
            raise ConfigError(f"mask weight must be >= 0, got {self.weight}")
        planes = _dare_planes(cfg, "SetMaskWeight")
        _set_planes(cfg, dataclasses.replace(planes, masks=True, mask_weight=float(self.weight)))

    def describe(self) -> str:
        return f"model.field.planes.masks = True, mask_weight = {self.weight:g}"


@dataclasses.dataclass(frozen=True)
class SetTrainFraction:
    """``datamanager.train_fraction = fraction`` (table S9: 0.75 and 0.5 of the training frames)."""

    fraction: float

    def apply(self, cfg: TrainConfig) -> None:
        if not 0 < self.fraction <= 1:
            raise ConfigError(f"train fraction must be in (0, 1], got {self.fraction}")
        cfg.datamanager.train_fraction = float(self.fraction)

    def describe(self) -> str:
        return f"datamanager.train_fraction = {self.fraction:g}"


@dataclasses.dataclass(frozen=True)
class SetSeed:
    """``seed = seed``: one of several seeds of the same variant (mean, spread and paired differences over seeds)."""

    seed: int

    def apply(self, cfg: TrainConfig) -> None:
        cfg.seed = int(self.seed)

    def describe(self) -> str:
        return f"seed = {self.seed}"


def as_dict(edit: Any) -> dict[str, Any]:
    """``{"edit": class name, **fields, "describe": text}`` for the report JSON."""
    return {"edit": type(edit).__name__, **dataclasses.asdict(edit), "describe": edit.describe()}


def apply_all(cfg: TrainConfig, edits: tuple[Any, ...]) -> TrainConfig:
    for e in edits:
        e.apply(cfg)
    return cfg
