"""Report modes: which variants a report trains.

A :class:`Variant` is a registered method plus a tuple of typed config edits (:mod:`.edits`). A :class:`Mode`
builds its variants from the scene, the methods asked for and the swept values:

==================  =========================================================  ==========================
mode                variants (defaults)                                         paper
==================  =========================================================  ==========================
``compare``         darenerf, darenerf-s, the scene's baseline                  main tables, equal budget
``equal-time``      darenerf vs the baseline under the same wall-clock budgets  table S8
``levels``          darenerf with wavelet levels 1, 2, 3                        table S7
``mask-weight``     darenerf-s with lambda_m 1e-10, 5e-11, 2.5e-11, 0           table S6
``train-fraction``  darenerf and the baseline on 75 % and 50 % of the frames    table S9
``filters``         darenerf with level-1 filters near_sym_a/b, antonini, legall  wavelet-function ablation
==================  =========================================================  ==========================

The baseline is not a hard-coded name: it is the registered method, serving the scene's kind, whose config equals
DaReNeRF's with the plane parameterisation set back to the dense grid (that is how DaReNeRF's configs are built,
see method_configs/darenerf.py), so a plugin method registered the same way is found too.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from typing import Any

from darenerf_plugin import registry
from darenerf_plugin.data.scene import SceneInfo
from darenerf_plugin.engine.train_config import OptimizerConfig
from darenerf_plugin.errors import ConfigError
from darenerf_plugin.planes.dense import DensePlaneConfig
from darenerf_plugin.report.edits import SetBiort, SetMaskWeight, SetTrainFraction, SetWaveletLevels, as_dict


@dataclasses.dataclass(frozen=True)
class Variant:
    """One trained run of a report: ``method``'s config with ``edits`` applied, named ``name``."""

    name: str
    method: str
    edits: tuple[Any, ...] = ()

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "method": self.method, "edits": [as_dict(e) for e in self.edits]}


@dataclasses.dataclass(frozen=True)
class ModeContext:
    """What a mode's variant builder sees."""

    scene: SceneInfo
    preset: str
    methods: tuple[str, ...] | None
    """``--methods`` (None = the mode's default)."""
    values: tuple[Any, ...] | None
    """``--values`` parsed with the mode's value type (None = the mode's default)."""

    def baseline(self) -> str:
        b = baseline_for("darenerf", self.scene, self.preset)
        if b is None:
            raise ConfigError(f"no registered baseline matches darenerf on this {self.scene.kind} scene; "
                              f"name the methods with --methods")
        return b


@dataclasses.dataclass(frozen=True)
class Mode:
    """A report mode (see the module docstring)."""

    name: str
    title: str
    help: str
    build: Callable[[ModeContext], list[Variant]]
    default_budgets: tuple[float, ...]
    """Wall-clock budgets in seconds when ``--budgets`` is not given; empty = train to max_steps (for ablations
    that compare at an equal number of steps and report the training time, as tables S6, S7, S9 do)."""
    summary_columns: tuple[str, ...]
    """Columns of the summary table (keys of an evaluation, see render.COLUMNS)."""
    value_type: Callable[[str], Any] | None = None
    """Parser of ``--values`` (None: the mode takes no values)."""
    value_label: str = ""


def _comparable(cfg: Any) -> Any:
    # dataclass equality compares every field recursively and requires the same classes (a dense and a DaRe
    # plane config never compare equal); much cheaper than serialize.to_dict, which scans package metadata
    return dataclasses.replace(cfg, method_name="")


def baseline_for(method: str, scene: SceneInfo, preset: str = "quick") -> str | None:
    """The registered method whose config for ``scene`` is ``method``'s with dense planes (None if none is)."""
    spec = registry.method(method)
    if spec is None:
        raise ConfigError(f"unknown method {method!r}; registered: {', '.join(registry.names(registry.METHOD_GROUP))}")
    cfg = spec.make_config(preset, scene)
    field = getattr(cfg.model, "field", None)
    if field is None or isinstance(getattr(field, "planes", None), DensePlaneConfig):
        return None
    dense = copy.deepcopy(cfg)
    dense.model.field.planes = DensePlaneConfig()  # type: ignore[attr-defined]
    # the wavelet bands' rate scales act on no parameter of dense planes (DaReNeRF's quick presets set one)
    plain = OptimizerConfig()
    dense.optim = dataclasses.replace(dense.optim, lowpass_lr_scale=plain.lowpass_lr_scale,
                                      highpass_lr_scale=plain.highpass_lr_scale)
    target = _comparable(dense)
    for name, other in sorted(registry.methods().items()):
        if name == method or scene.kind not in other.scene_kinds:
            continue
        if _comparable(other.make_config(preset, scene)) == target:
            return name
    return None


def _methods(ctx: ModeContext, default: tuple[str, ...]) -> tuple[str, ...]:
    methods = ctx.methods or default
    for m in methods:
        spec = registry.method(m)
        if spec is None:
            raise ConfigError(f"unknown method {m!r}; registered: {', '.join(registry.names(registry.METHOD_GROUP))}")
        if ctx.scene.kind not in spec.scene_kinds:
            alt = spec.alternatives.get(ctx.scene.kind)
            raise ConfigError(f"{m} does not train {ctx.scene.kind} scenes" + (f"; use {alt}" if alt else ""))
    return tuple(methods)


def _compare(ctx: ModeContext) -> list[Variant]:
    methods = _methods(ctx, ("darenerf", "darenerf-s", ctx.baseline()) if ctx.methods is None else ())
    return [Variant(m, m) for m in methods]


def _equal_time(ctx: ModeContext) -> list[Variant]:
    methods = _methods(ctx, ("darenerf", ctx.baseline()) if ctx.methods is None else ())
    return [Variant(m, m) for m in methods]


def _sweep(default_methods: Callable[[ModeContext], tuple[str, ...]], default_values: tuple[Any, ...],
           edit: Callable[[Any], Any], label: Callable[[Any], str]) -> Callable[[ModeContext], list[Variant]]:
    def build(ctx: ModeContext) -> list[Variant]:
        methods = _methods(ctx, default_methods(ctx) if ctx.methods is None else ())
        values = ctx.values if ctx.values is not None else default_values
        if not values:
            raise ConfigError("--values is empty")
        return [Variant(f"{m} {label(v)}", m, (edit(v),)) for m in methods for v in values]

    return build


def _float_list(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--values: {text!r} is not a number") from None


def _int_value(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"--values: {text!r} is not an integer") from None


DEFAULT_BUDGETS = (30.0, 60.0, 120.0, 300.0, 600.0)

MODES: dict[str, Mode] = {
    m.name: m
    for m in [
        Mode("compare", "DaReNeRF, DaReNeRF-S and the baseline under the same budgets",
             "darenerf, darenerf-s and the scene's baseline (--methods to change)", _compare, DEFAULT_BUDGETS,
             ("step", "train_seconds", "psnr", "ssim", "dssim", "lpips", "dense_mb", "compressed_mb", "sparsity")),
        Mode("equal-time", "Equal training time: DaReNeRF vs the baseline (table S8)",
             "darenerf and the baseline evaluated at the same wall-clock budgets", _equal_time, DEFAULT_BUDGETS,
             ("step", "train_seconds", "psnr", "ssim", "dssim", "lpips", "dense_mb")),
        Mode("levels", "Wavelet levels (table S7: PSNR, model size, training time)",
             "darenerf with wavelet levels --values (default 1 2 3), same steps", 
             _sweep(lambda c: ("darenerf",), (1, 2, 3), SetWaveletLevels, lambda v: f"J={v}"), (),
             ("psnr", "dense_mb", "train_seconds", "step", "seconds_per_step"), _int_value, "levels"),
        Mode("mask-weight", "Mask weight lambda_m (table S6: sparsity, size, PSNR)",
             "darenerf-s with mask weights --values (default 1e-10 5e-11 2.5e-11 0), same steps",
             _sweep(lambda c: ("darenerf-s",), (1e-10, 5e-11, 2.5e-11, 0.0), SetMaskWeight,
                    lambda v: f"lambda_m={v:g}"), (),
             ("sparsity", "dense_mb", "kept_mb", "compressed_mb", "psnr", "ssim", "lpips", "train_seconds"),
             _float_list, "lambda_m"),
        Mode("train-fraction", "Training on a fraction of the training frames (table S9)",
             "darenerf and the baseline on --values of the training images (default 0.75 0.5), same steps",
             _sweep(lambda c: ("darenerf", c.baseline()), (0.75, 0.5), SetTrainFraction, lambda v: f"{v:.0%}"),
             (), ("psnr", "ssim", "lpips", "train_seconds", "step"), _float_list, "train fraction"),
        Mode("filters", "Level-1 wavelet filters (wavelet-function ablation)",
             "darenerf with level-1 filters --values (default near_sym_a near_sym_b antonini legall), same steps",
             _sweep(lambda c: ("darenerf",), ("near_sym_a", "near_sym_b", "antonini", "legall"), SetBiort,
                    lambda v: v), (),
             ("psnr", "ssim", "lpips", "dense_mb", "train_seconds", "seconds_per_step"), str, "biort"),
    ]
}


def build_variants(mode: str, ctx: ModeContext) -> list[Variant]:
    if mode not in MODES:
        raise ConfigError(f"unknown mode {mode!r}; choose from {', '.join(MODES)}")
    variants = MODES[mode].build(ctx)
    names = [v.name for v in variants]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError(f"duplicate variant names {sorted(dup)} (a method or value given twice?)")
    return variants


def parse_values(mode: str, raw: tuple[str, ...] | None) -> tuple[Any, ...] | None:
    if raw is None:
        return None
    m = MODES[mode]
    if m.value_type is None:
        raise ConfigError(f"--values has no meaning in mode {mode}")
    return tuple(m.value_type(v) for v in raw)
