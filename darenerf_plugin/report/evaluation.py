"""Checkpoint evaluation for the report: test metrics on a subset of images, and model sizes.

The images are rendered and scored by :func:`darenerf_plugin.engine.evaluate.evaluate_images`, the path
``darenerf-eval`` takes (PSNR, SSIM, D-SSIM and LPIPS of the clamped render; a non-finite render is counted and
makes the means null). The report evaluates a trainer's live model (no checkpoint reload).

Sizes:

* ``dense_bytes``: the finished model's parameters at their stored precision (for DaReNeRF the DTCWT
  coefficients, 4x the dense plane texels at level 1; DaReNeRF-S's mask logits are training state and not
  counted, so its dense size is DaReNeRF's: ``utils.sizes.dense_model_bytes``).
* ``kept_bytes`` (masked models only): the MWN quick estimate -- fp32 for each coefficient the hard masks keep,
  1 bit per mask entry, fp32 for every other parameter. An estimate, labelled as such.
* ``compressed_bytes``: the size of the model file ``darenerf-export`` writes (encoded in memory).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from darenerf_plugin.engine.evaluate import ImageEvaluation, evaluate_images, paper_lpips_net
from darenerf_plugin.eval.lpips import lpips_available
from darenerf_plugin.export.evaluation import compressed_summary
from darenerf_plugin.export.model_file import find_plane_param
from darenerf_plugin.planes.dare import DarePlanes
from darenerf_plugin.utils.sizes import dense_model_bytes

REPORT_METRICS = ("psnr", "ssim", "dssim")
"""The metrics of every report evaluation, before LPIPS."""


def lpips_nets_for(choice: str, family: str) -> tuple[str, ...]:
    """LPIPS backbones: ``auto`` follows the paper per dataset family (:func:`paper_lpips_net`)."""
    if choice == "none":
        return ()
    if choice == "both":
        return ("alex", "vgg")
    if choice == "auto":
        return (paper_lpips_net(family),)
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


def evaluate_report_images(model: Any, datamanager: Any, ids: Sequence[int], lpips_nets: tuple[str, ...],
                           chunk: int = -1) -> ImageEvaluation:
    """Render and score test images ``ids`` with the live ``model`` (the report's metrics)."""
    keys = REPORT_METRICS + tuple(f"lpips_{n}" for n in lpips_nets)
    return evaluate_images(model, datamanager, ids, keys, chunk=chunk)


def per_image_columns(ev: ImageEvaluation) -> dict[str, list[Any]]:
    """The report JSON's per-image values: ``{"id": [...], "<metric>": [...]}`` (one column per metric)."""
    cols: dict[str, list[Any]] = {"id": [r["id"] for r in ev.rows]}
    for k in ev.metrics:
        cols[k] = [r[k] for r in ev.rows]
    return cols


def sizes(model: Any) -> dict[str, Any]:
    """dense_bytes, and for masked DaRe planes kept_bytes / sparsity (see the module docstring)."""
    dense = dense_model_bytes(model)
    out: dict[str, Any] = {"dense_bytes": dense, "kept_bytes": None, "sparsity": None}
    found = find_plane_param(model)
    planes = found[1] if found is not None else None
    if isinstance(planes, DarePlanes) and planes.config.masks:
        logits = planes.mask_logits()
        kept = planes.kept_count()
        n_masked = sum(m.numel() for m in logits)
        mask_ids = {id(m) for m in logits}
        coef = list(planes.lowpass) + [h for hs in planes.highpass for h in hs]
        coef_ids = {id(c) for c in coef}
        other = sum(p.numel() for p in model.parameters() if id(p) not in mask_ids and id(p) not in coef_ids)
        # masks cover the coefficients one to one (the lowpass too unless mask_lowpass=False)
        unmasked_coef = sum(c.numel() for c in coef) - n_masked
        out["kept_bytes"] = 4 * (kept + unmasked_coef + other) + (n_masked + 7) // 8
        out["sparsity"] = 1.0 - kept / max(n_masked, 1)
    return out


def compressed_bytes(model: Any, config: Any) -> tuple[int | None, str | None]:
    """Size of the model file ``darenerf-export`` would write for ``model`` (encoded in memory), or (None, why
    not) when it cannot be encoded (a plugin's tensor the file format cannot store)."""
    try:
        return compressed_summary(model, getattr(config, "method_name", "")).file_bytes, None
    except ValueError as exc:
        return None, f"{type(exc).__name__}: {exc}"
