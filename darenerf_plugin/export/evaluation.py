"""The numbers ``darenerf-eval`` reports for the compressed model: its size, the kept fraction of the
coefficients, and the PSNR of the model rebuilt from the compressed bytes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from darenerf_plugin.engine.checkpoint import load_model_state
from darenerf_plugin.engine.evaluate import ImageEvaluation, evaluate_images
from darenerf_plugin.export.model_file import (
    ExportSummary,
    decode_model,
    encode_model,
    find_plane_param,
    summarize,
    write_model_file,
)
from darenerf_plugin.planes.dare import DarePlanes


def is_masked(model: torch.nn.Module) -> bool:
    """Whether the model's planes are DTCWT coefficients with DaReNeRF-S masks."""
    found = find_plane_param(model)
    return found is not None and isinstance(found[1], DarePlanes) and bool(found[1].config.masks)


def compressed_summary(model: torch.nn.Module, method: str = "", step: int = 0) -> ExportSummary:
    """What the model file of ``model`` would hold, encoded in memory (nothing is written)."""
    data, header = encode_model(model, method=method, step=step)
    return summarize(model, data, header)


def _decoded_planes(model: torch.nn.Module) -> list[torch.Tensor]:
    found = find_plane_param(model)
    return [] if found is None else [p.detach().clone() for p in found[1].decode()]


@torch.no_grad()
def decoded_psnr(model: torch.nn.Module, datamanager: Any, data: bytes, ids: list[int] | None,
                 chunk: int = -1, source: str = "<bytes>") -> float:
    """Mean test PSNR over ``ids`` of ``model`` rebuilt from the model-file bytes ``data``; the model's own
    parameters are put back afterwards."""
    own = {k: v.detach().clone() for k, v in model.state_dict().items()}
    try:
        load_model_state(model, decode_model(data, source=source)[1])
        return evaluate_images(model, datamanager, ids, ("psnr",), chunk=chunk).means()["psnr"]
    finally:
        load_model_state(model, own)


@torch.no_grad()
def compressed_results(loaded: Any, path: Path, reference: ImageEvaluation, chunk: int = -1) -> dict[str, Any]:
    """Write the run's model file to ``path``, rebuild the model from it, and measure it.

    The rebuilt model is rendered only where its decoded planes differ from the fp32 model's (``reference``, the
    evaluation of the fp32 model on the same images, is reused otherwise: the file stores everything but the
    planes losslessly). The model is restored to its fp32 state afterwards, so the caller can go on using it.

    Returns:
        ``model_bytes_compressed`` (file size), ``psnr_compressed`` (mean test PSNR of the rebuilt model, over the
        images of ``reference``), ``compressed_rendered`` (whether it was rendered) and, for masked models,
        ``mask_kept_fraction`` (kept / all plane coefficients, an unmasked lowpass counting as kept).
    """
    model = loaded.pipeline.model
    summary = write_model_file(model, path, method=loaded.config.method_name, step=loaded.step)
    fp32 = {k: v.detach().clone() for k, v in model.state_dict().items()}
    data = path.read_bytes()
    before = _decoded_planes(model)
    try:
        load_model_state(model, decode_model(data, source=str(path))[1])
        after = _decoded_planes(model)
    finally:
        load_model_state(model, fp32)
    same = len(before) == len(after) and all(torch.equal(a, b) for a, b in zip(before, after))
    if same:
        psnr = reference.means()["psnr"]
    else:
        ids = [r["id"] for r in reference.rows]
        psnr = decoded_psnr(model, loaded.pipeline.datamanager, data, ids, chunk=chunk, source=str(path))
    out: dict[str, Any] = {"model_bytes_compressed": summary.file_bytes, "psnr_compressed": psnr,
                           "compressed_rendered": not same}
    if summary.masked:
        out["mask_kept_fraction"] = summary.kept_fraction
    return out
