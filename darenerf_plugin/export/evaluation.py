"""The numbers ``darenerf-eval`` reports for the compressed model: its size, the kept fraction of the
coefficients, and the PSNR of the model rebuilt from the compressed bytes."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

from darenerf_plugin.engine.checkpoint import load_model_state
from darenerf_plugin.engine.evaluate import ImageEvaluation, evaluate_images
from darenerf_plugin.export.model_file import (
    VERSION,
    ExportOptions,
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


def file_settings(options: ExportOptions | None = None) -> dict[str, Any]:
    """How a model file is written (``results.model_file`` of darenerf-eval): its format version and bit depths,
    so that sizes and PSNRs measured under different defaults are told apart."""
    o = options or ExportOptions()
    return {"version": VERSION, "lowpass_bits": o.bits_of("lowpass"), "highpass_bits": o.bits_of("highpass"),
            "bits": o.bits, "network_bits": o.network_bits, "values_codec": o.values_codec}


def compressed_summary(model: torch.nn.Module, method: str = "", step: int = 0) -> ExportSummary:
    """What the model file of ``model`` would hold, encoded in memory (nothing is written)."""
    data, header = encode_model(model, method=method, step=step)
    return summarize(model, data, header)


def _rendered_state(model: torch.nn.Module) -> list[torch.Tensor]:
    """What the model renders from: its decoded planes and every state tensor outside the plane parameterisation
    (networks, lines, occupancy grid, ...). Mask logits are left out: the file rebuilds them as +-1, the same hard
    masks, and the decoded planes already carry their effect."""
    found = find_plane_param(model)
    if found is None:
        return [v.detach().clone() for v in model.state_dict().values()]
    prefix = found[0] + "."
    return ([p.detach().clone() for p in found[1].decode()]
            + [v.detach().clone() for k, v in model.state_dict().items() if not k.startswith(prefix)])


@contextlib.contextmanager
def _restored(model: torch.nn.Module) -> Iterator[None]:
    """Put the model's own parameters and buffers back when the block ends."""
    own = {k: v.detach().clone() for k, v in model.state_dict().items()}
    try:
        yield
    finally:
        load_model_state(model, own)


@torch.no_grad()
def decoded_psnr(model: torch.nn.Module, datamanager: Any, state: dict[str, torch.Tensor], ids: list[int] | None,
                 chunk: int = -1) -> float:
    """Mean test PSNR over ``ids`` of ``model`` rebuilt from ``state`` (a decoded model file,
    :func:`decode_model`); the model's own parameters are put back afterwards."""
    with _restored(model):
        load_model_state(model, state)
        return evaluate_images(model, datamanager, ids, ("psnr",), chunk=chunk).means()["psnr"]


@torch.no_grad()
def compressed_results(loaded: Any, path: Path, reference: ImageEvaluation, chunk: int = -1) -> dict[str, Any]:
    """Write the run's model file to ``path``, rebuild the model from it, and measure it.

    The rebuilt model is rendered only where what it renders from (decoded planes, networks, buffers) differs
    from the fp32 model's; otherwise ``reference``, the evaluation of the fp32 model on the same images, is
    reused. The model is restored to its fp32 state afterwards, so the caller can go on using it.

    Returns:
        ``model_bytes_compressed`` (file size), ``psnr_compressed`` (mean test PSNR of the rebuilt model, over the
        images of ``reference``), ``compressed_rendered`` (whether it was rendered), ``model_file``
        (:func:`file_settings`) and, for masked models,
        ``mask_kept_fraction`` (kept / all plane coefficients, an unmasked lowpass counting as kept).
    """
    model = loaded.pipeline.model
    options = ExportOptions()
    summary = write_model_file(model, path, method=loaded.config.method_name, step=loaded.step, options=options)
    _, state = decode_model(path.read_bytes(), source=str(path))
    before = _rendered_state(model)
    with _restored(model):
        load_model_state(model, state)
        after = _rendered_state(model)
        same = len(before) == len(after) and all(a.shape == b.shape and torch.equal(a, b.to(a.dtype))
                                                 for a, b in zip(before, after))
        if same:
            psnr = reference.means()["psnr"]
        else:
            ids = [r["id"] for r in reference.rows]
            psnr = evaluate_images(model, loaded.pipeline.datamanager, ids, ("psnr",), chunk=chunk).means()["psnr"]
    out: dict[str, Any] = {"model_bytes_compressed": summary.file_bytes, "psnr_compressed": psnr,
                           "compressed_rendered": not same, "model_file": file_settings(options)}
    if summary.masked:
        out["mask_kept_fraction"] = summary.kept_fraction
    return out
