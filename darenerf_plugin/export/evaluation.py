"""The numbers ``darenerf-eval`` reports for the compressed model file: its size, the kept fraction of the
coefficients, and the PSNR of the model reloaded from it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from darenerf_plugin.engine.checkpoint import load_model_state
from darenerf_plugin.engine.evaluate import render_test_images
from darenerf_plugin.engine.loading import LoadedRun
from darenerf_plugin.eval import metrics
from darenerf_plugin.export.model_file import find_plane_param, load_model_file, write_model_file
from darenerf_plugin.planes.dare import DarePlanes


def has_dare_planes(loaded: LoadedRun) -> bool:
    """Whether the run's field stores its planes as DTCWT coefficients (``darenerf-eval`` exports those by
    default)."""
    found = find_plane_param(loaded.pipeline.model)
    return found is not None and isinstance(found[1], DarePlanes)


def mean_test_psnr(loaded: LoadedRun, chunk: int) -> float | None:
    """Mean PSNR over the test images (finite values only, as ``results.psnr``)."""
    values: list[float] = []

    def score(i: int, pred: torch.Tensor, gt: torch.Tensor) -> None:
        v = metrics.finite_or_none(metrics.psnr(pred, gt))
        if v is not None:
            values.append(v)

    render_test_images(loaded, chunk, score)
    return sum(values) / len(values) if values else None


def compressed_results(loaded: LoadedRun, path: Path, chunk: int = 8192) -> dict[str, Any]:
    """Write the run's model file to ``path``, reload the model from it, and measure it.

    The model is restored to its fp32 state afterwards, so the caller can go on evaluating it.

    Returns:
        ``model_bytes_compressed`` (file size), ``psnr_compressed`` (mean test PSNR of the reloaded model) and,
        for masked models, ``mask_kept_fraction`` (kept / all plane coefficients, an unmasked lowpass counting
        as kept).
    """
    model = loaded.pipeline.model
    method = loaded.config.method_name
    summary = write_model_file(model, path, method=method, step=loaded.step)
    fp32 = {k: v.detach().clone() for k, v in model.state_dict().items()}
    try:
        load_model_file(model, path, method=method)
        psnr = mean_test_psnr(loaded, chunk)
    finally:
        load_model_state(model, fp32)
    out: dict[str, Any] = {"model_bytes_compressed": summary.file_bytes, "psnr_compressed": psnr}
    if summary.masked:
        out["mask_kept_fraction"] = summary.kept_fraction
    return out
