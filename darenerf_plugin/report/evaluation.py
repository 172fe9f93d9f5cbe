"""Checkpoint evaluation for the report: test metrics on a subset of images, and model sizes.

The metrics are those of ``darenerf-eval`` (:mod:`darenerf_plugin.engine.evaluate`): per-image PSNR, SSIM,
MS-SSIM / D-SSIM and LPIPS, averaged over images, on the clamped render of each test image. The report evaluates
a trainer's live model (no checkpoint reload), in eval mode and without gradients, and restores training mode.

Sizes:

* ``dense_bytes``: every parameter at its stored precision (what the checkpoint's model holds; for DaReNeRF the
  DTCWT coefficients, 4x the dense plane texels at level 1, and for DaReNeRF-S the masks too).
* ``kept_bytes`` (masked models only): the MWN quick estimate -- fp32 for each coefficient the hard masks keep,
  1 bit per mask entry, fp32 for every other parameter. An estimate, labelled as such.
* ``compressed_bytes``: the size ``darenerf_plugin.export`` reports, when that module is importable (it is
  optional and looked up at run time; see :func:`compressed_bytes`).
"""

from __future__ import annotations

import importlib
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from darenerf_plugin.eval import metrics
from darenerf_plugin.eval.lpips import LPIPSUnavailable, lpips_available, lpips_distance


def image_ids(total: int, n: int | None) -> list[int]:
    """``n`` evenly spaced test image indices out of ``total`` (all when n is None or >= total)."""
    if total <= 0:
        return []
    n = total if n is None else max(1, min(n, total))
    return sorted({round(i * (total - 1) / max(n - 1, 1)) for i in range(n)})


def lpips_nets_for(choice: str, family: str) -> tuple[str, ...]:
    """LPIPS backbones: ``auto`` follows the paper per dataset family (supplementary E: VGG on D-NeRF, AlexNet on
    Plenoptic; TensoRF reports both on static scenes, AlexNet first)."""
    if choice == "none":
        return ()
    if choice == "both":
        return ("alex", "vgg")
    if choice == "auto":
        return ("vgg",) if family == "dnerf" else ("alex",)
    return (choice,)


def available_nets(nets: tuple[str, ...]) -> tuple[tuple[str, ...], dict[str, str]]:
    ok, missing = [], {}
    for n in nets:
        good, why = lpips_available(n)
        if good:
            ok.append(n)
        else:
            missing[n] = why
    return tuple(ok), missing


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return sum(vals) / len(vals) if vals else None


@torch.no_grad()
def evaluate_images(model: Any, datamanager: Any, ids: list[int], lpips_nets: tuple[str, ...],
                    chunk: int = 8192) -> dict[str, Any]:
    """Render and score test images ``ids`` with the live ``model``.

    Returns ``{"per_image": {"id": [...], "psnr": [...], "ssim": [...], "dssim": [...], "lpips_<net>": [...]},
    "render_seconds", "metric_seconds"}``; :func:`mean_metrics` averages any subset of it.
    """
    was_training = model.training
    model.eval()
    render_s = metric_s = 0.0
    keys = ["psnr", "ssim", "dssim"] + [f"lpips_{n}" for n in lpips_nets]
    per: dict[str, list[Any]] = {"id": [], **{k: [] for k in keys}}
    try:
        for i in ids:
            rays, gt = datamanager.eval_image(i)
            t0 = time.perf_counter()
            pred = model.render(rays, chunk=chunk)["rgb"].view(gt.shape).clamp(0, 1)
            if pred.device.type == "cuda":
                torch.cuda.synchronize()
            pred = pred.cpu()
            t1 = time.perf_counter()
            per["id"].append(i)
            per["psnr"].append(metrics.finite_or_none(metrics.psnr(pred, gt)))
            per["ssim"].append(float(metrics.ssim(pred, gt)))
            per["dssim"].append((1.0 - float(metrics.ms_ssim(pred, gt))) / 2.0)
            for net in lpips_nets:
                try:
                    per[f"lpips_{net}"].append(float(lpips_distance(pred, gt, net=net)))
                except (LPIPSUnavailable, ValueError):
                    per[f"lpips_{net}"].append(None)
            render_s += t1 - t0
            metric_s += time.perf_counter() - t1
    finally:
        model.train(was_training)
    return {"per_image": per, "render_seconds": render_s, "metric_seconds": metric_s}


def mean_metrics(per_image: dict[str, list[Any]], ids: list[int] | None = None) -> dict[str, float | None]:
    """Mean of every metric in ``per_image`` over the images ``ids`` (all when None); None-valued images are
    left out of a metric's mean (as darenerf-eval does)."""
    keep = [j for j, i in enumerate(per_image["id"]) if ids is None or i in set(ids)]
    return {k: _mean([v[j] for j in keep]) for k, v in per_image.items() if k != "id"}


def _plane_param(model: Any) -> Any:
    return getattr(getattr(model, "field", None), "planes", None)


def sizes(model: Any) -> dict[str, Any]:
    """dense_bytes, and for masked DaRe planes kept_bytes / sparsity (see the module docstring)."""
    dense = sum(p.numel() * p.element_size() for p in model.parameters())
    out: dict[str, Any] = {"dense_bytes": dense, "kept_bytes": None, "sparsity": None}
    planes = _plane_param(model)
    logits = planes.mask_logits() if planes is not None and hasattr(planes, "mask_logits") else []
    if logits:
        kept = int(sum(int((m >= 0).sum()) for m in logits))
        n_masked = int(sum(m.numel() for m in logits))
        mask_ids = {id(m) for m in logits}
        coef = list(planes.lowpass) + [h for hs in planes.highpass for h in hs]
        coef_ids = {id(c) for c in coef}
        other = sum(p.numel() for p in model.parameters() if id(p) not in mask_ids and id(p) not in coef_ids)
        # masks cover the coefficients one to one (the lowpass too unless mask_lowpass=False)
        unmasked_coef = sum(c.numel() for c in coef) - n_masked
        out["kept_bytes"] = 4 * (kept + unmasked_coef + other) + (n_masked + 7) // 8
        out["sparsity"] = 1.0 - kept / max(n_masked, 1)
    return out


_EXPORT_HOOKS = ("compressed_size", "compressed_bytes")


def compressed_bytes(model: Any, config: Any) -> tuple[int | None, str | None]:
    """Size of the model file ``darenerf_plugin.export`` writes for ``model``, or (None, why not).

    Looked up at run time, so the report works without that module. Used, in order: a ``compressed_size(model)``
    or ``compressed_bytes(model)`` function returning a byte count; else ``write_model_file(model, path,
    method=..., step=...)`` into a temporary folder, whose size is taken. Failures are reported (in the JSON),
    never raised: the export module belongs to another part of the project.
    """
    try:
        mod = importlib.import_module("darenerf_plugin.export")
    except ImportError as exc:
        return None, f"darenerf_plugin.export not importable ({exc})"
    for name in _EXPORT_HOOKS:
        fn = getattr(mod, name, None)
        if callable(fn):
            try:
                return int(fn(model)), None
            except Exception as exc:  # another engineer's module: report, do not crash the report
                return None, f"export.{name} failed: {type(exc).__name__}: {exc}"
    writer = getattr(mod, "write_model_file", None)
    if not callable(writer):
        return None, f"darenerf_plugin.export has none of {', '.join(_EXPORT_HOOKS)}, write_model_file"
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"model{getattr(mod, 'SUFFIX', '.bin')}"
        try:
            summary = writer(model, path, method=getattr(config, "method_name", ""))
        except Exception as exc:
            return None, f"export.write_model_file failed: {type(exc).__name__}: {exc}"
        size = getattr(summary, "file_bytes", None)
        if size is None and path.is_file():
            size = path.stat().st_size
        return (int(size), None) if size is not None else (None, "export.write_model_file wrote no file")


def is_masked(model: Any) -> bool:
    planes = _plane_param(model)
    return bool(planes is not None and getattr(getattr(planes, "config", None), "masks", False))
