"""Diagnostic: how many DTCWT coefficients a trained DaReNeRF needs, against what DaReNeRF-S's learned masks keep.

For each DaReNeRF run (``--run``, several allowed) the script prunes the trained coefficients by magnitude,
without retraining, to each kept fraction of ``--keep``: masks are attached to the planes (logit +1 where
``|c|`` reaches the threshold, -1 elsewhere), the test views are rendered and scored, and the model file that
DaReNeRF-S would write with those masks is encoded (``darenerf-export``'s format and default bit depths) to give
its size. ``--scope global`` uses one threshold over all coefficient tensors, so the small subband coefficients
go first; ``per-tensor`` keeps the same fraction of every tensor. A DaReNeRF-S run (``--run`` of a run with
masks) is scored as trained, with its own kept fraction and file size, for comparison.

It separates the two causes of a DaReNeRF-S deficit: if magnitude pruning of DaReNeRF at DaReNeRF-S's kept
fraction loses less than DaReNeRF-S does, the masks training with the planes cost the PSNR; if it loses as much
or more, the scene needs more coefficients than that fraction holds.

Usage::

    python benchmarks/diag_prune.py --run RUN_DARE [RUN_DARE_S ...] --keep 1 0.2 0.1 0.07 0.05 \\
        --eval-images 10 --json outputs/diag_prune.json
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

import benchlib
from darenerf_plugin.engine.evaluate import evaluate_images, evenly_spaced
from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.export.model_file import encode_model, find_plane_param, summarize
from darenerf_plugin.planes.dare import DarePlanes
from darenerf_plugin.planes.masks import kept_fraction
from darenerf_plugin.utils.sizes import dense_model_bytes


def dare_planes(model: nn.Module, run: Path) -> DarePlanes:
    found = find_plane_param(model)
    if found is None or not isinstance(found[1], DarePlanes):
        raise SystemExit(f"{run}: not a DaReNeRF run (its planes are not DTCWT coefficients)")
    return found[1]


def coefficient_tensors(planes: DarePlanes) -> list[nn.Parameter]:
    """Every coefficient tensor, in mask_logits() order (the lowpass maps, then each plane's subbands)."""
    return planes.lowpass_parameters() + planes.highpass_parameters()


def thresholds(tensors: list[torch.Tensor], keep: float, scope: str) -> list[float]:
    """Magnitude threshold per tensor that keeps the fraction ``keep`` (``|c| >= threshold``), one over all the
    tensors (``global``) or one per tensor (``per-tensor``)."""
    if keep >= 1.0:
        return [-1.0] * len(tensors)
    mags = [t.detach().abs().flatten().numpy() for t in tensors]

    def kth(m: np.ndarray) -> float:  # the smallest kept magnitude (at least one element kept)
        i = min(int(round((1.0 - keep) * m.size)), m.size - 1)
        return float(np.partition(m, i)[i])

    if scope == "global":
        return [kth(np.concatenate(mags))] * len(tensors)
    return [kth(m) for m in mags]


def attach_masks(planes: DarePlanes, thr: list[float]) -> None:
    """Give ``planes`` DaReNeRF-S masks that keep the coefficients with ``|c| >= thr`` (lowpass included)."""
    tensors = coefficient_tensors(planes)
    logits = [torch.where(t.detach().abs() >= th, 1.0, -1.0) for t, th in zip(tensors, thr)]
    n_low = len(planes.lowpass)
    planes.lowpass_mask = nn.ParameterList([nn.Parameter(m) for m in logits[:n_low]])
    rest = iter(logits[n_low:])
    planes.highpass_mask = nn.ModuleList([nn.ParameterList([nn.Parameter(next(rest)) for _ in hs])
                                          for hs in planes.highpass])


def score(loaded: Any, ids: list[int]) -> float:
    ev = evaluate_images(loaded.pipeline.model, loaded.pipeline.datamanager, ids, ("psnr",))
    if ev.num_nonfinite:
        raise SystemExit(f"{loaded.run}: {ev.num_nonfinite} test renders not finite")
    return float(ev.means()["psnr"])


def file_row(model: nn.Module, dense_bytes: int) -> dict[str, Any]:
    data, header = encode_model(model)
    s = summarize(model, data, header)
    return {"kept_fraction": s.kept_fraction, "file_bytes": s.file_bytes,
            "file_over_dense": s.file_bytes / dense_bytes}


def lowpass_kept(planes: DarePlanes) -> float | None:
    """Kept fraction of the lowpass coefficients (None without lowpass masks)."""
    return None if planes.lowpass_mask is None else kept_fraction(list(planes.lowpass_mask))


def study_run(run: Path, keeps: list[float], scope: str, n_images: int, step: int | None) -> dict[str, Any]:
    checkpoint = None if step is None else run / "checkpoints" / f"step-{step:09d}.pt"
    if checkpoint is not None and not checkpoint.is_file():
        raise SystemExit(f"{checkpoint}: no such checkpoint (--step {step})")
    loaded = load_run(run, device="cpu", checkpoint=checkpoint)
    model = loaded.pipeline.model
    planes = dare_planes(model, run)
    ids = evenly_spaced(loaded.pipeline.datamanager.num_eval_images(), n_images)
    dense = dense_model_bytes(model)
    out: dict[str, Any] = {"run": str(run), "method": loaded.config.method_name, "step": loaded.step,
                           "eval_images": len(ids), "dense_bytes": dense, "rows": []}
    if planes.lowpass_mask is not None or planes.highpass_mask is not None:  # DaReNeRF-S: as trained
        row = {"pruning": "learned masks", **file_row(model, dense), "lowpass_kept_fraction": lowpass_kept(planes),
               "test_psnr": score(loaded, ids)}
        out["rows"].append(row)
        print(_line(run, row), flush=True)
        return out
    for keep in keeps:
        attach_masks(planes, thresholds(coefficient_tensors(planes), keep, scope))
        row = {"pruning": f"magnitude ({scope})", "keep": keep, **file_row(model, dense),
               "lowpass_kept_fraction": lowpass_kept(planes), "test_psnr": score(loaded, ids)}
        out["rows"].append(row)
        print(_line(run, row), flush=True)
    return out


def _line(run: Path, r: dict[str, Any]) -> str:
    return (f"{run}: {r['pruning']:>20} kept {r['kept_fraction']:7.2%} (lowpass {r['lowpass_kept_fraction']:.2%})"
            f"  file {r['file_bytes'] / 1e6:6.2f} MB = {r['file_over_dense']:6.2%} of dense"
            f"  test PSNR {r['test_psnr']:.2f}")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, nargs="+", required=True, help="DaReNeRF (and DaReNeRF-S) run folders")
    ap.add_argument("--keep", type=float, nargs="+", default=[1.0, 0.2, 0.1, 0.07, 0.05, 0.03],
                    help="kept fractions of the coefficients to prune DaReNeRF runs to")
    ap.add_argument("--scope", choices=["global", "per-tensor"], default="global",
                    help="one magnitude threshold for all coefficient tensors, or the same fraction of each")
    ap.add_argument("--eval-images", type=int, default=10, help="evenly spaced test images scored per case")
    ap.add_argument("--step", type=int, default=None,
                    help="load each run's checkpoint of this step (default: its newest)")
    ap.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    args = ap.parse_args(argv)
    for k in args.keep:
        if not 0.0 < k <= 1.0:
            ap.error(f"--keep: fractions in (0, 1], got {k}")
    torch.set_num_threads(args.threads)
    res = {"machine": benchlib.machine_info(torch.device("cpu"), args.threads), "scope": args.scope,
           "runs": [study_run(r, args.keep, args.scope, args.eval_images, args.step) for r in args.run]}
    benchlib.write_json(args.json, res)
    return res


if __name__ == "__main__":
    main()
