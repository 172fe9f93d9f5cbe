"""Evaluation of a run on its test split: PSNR, SSIM, MS-SSIM / D-SSIM, LPIPS (alex, vgg), speed and size."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import torch

from darenerf_plugin.engine.loading import LoadedRun
from darenerf_plugin.eval import metrics
from darenerf_plugin.eval.lpips import LPIPSUnavailable, lpips_distance
from darenerf_plugin.utils.io import atomic_write_text

LPIPS_NETS = ("alex", "vgg")


def _mean_std(values: list[float | None]) -> tuple[float | None, float | None]:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return None, None
    t = torch.tensor(vals, dtype=torch.float64)
    return float(t.mean()), float(t.std(unbiased=False))


def render_test_images(loaded: LoadedRun, chunk: int, on_image: Callable[[int, torch.Tensor, torch.Tensor], None]
                       ) -> tuple[float, int]:
    """Render every test image; calls ``on_image(i, pred (H, W, 3), gt (H, W, 3))``. Returns (seconds, rays)."""
    dm = loaded.pipeline.datamanager
    model = loaded.pipeline.model
    seconds, rays = 0.0, 0
    for i in range(dm.num_eval_images()):
        batch, gt = dm.eval_image(i)
        t0 = time.perf_counter()
        out = model.render(batch, chunk=chunk)
        if batch.origins.device.type == "cuda":
            torch.cuda.synchronize()
        seconds += time.perf_counter() - t0
        rays += len(batch)
        on_image(i, out["rgb"].view(gt.shape).clamp(0, 1).cpu(), gt)
    return seconds, rays


def evaluate(loaded: LoadedRun, chunk: int = 8192, lpips_nets: tuple[str, ...] = LPIPS_NETS,
             extra_results: dict[str, Any] | None = None) -> dict[str, Any]:
    """Metrics over all test images, in the shape of nerfstudio's ns-eval output plus per-image values."""
    dm = loaded.pipeline.datamanager
    test = dm.test
    if test is None or dm.num_eval_images() == 0:
        raise ValueError("the dataset has no test images")
    unavailable: dict[str, str] = {}
    per_image: list[dict[str, Any]] = []

    def score(i: int, pred: torch.Tensor, gt: torch.Tensor) -> None:
        row: dict[str, Any] = {"name": test.image_names[i]}
        row["psnr"] = metrics.finite_or_none(metrics.psnr(pred, gt))
        row["ssim"] = float(metrics.ssim(pred, gt))
        ms = float(metrics.ms_ssim(pred, gt))
        row["ms_ssim"] = ms
        row["dssim"] = (1.0 - ms) / 2.0
        for net in lpips_nets:
            if net in unavailable:
                row[f"lpips_{net}"] = None
                continue
            try:
                row[f"lpips_{net}"] = float(lpips_distance(pred, gt, net=net))
            except (LPIPSUnavailable, ValueError) as exc:
                unavailable[net] = str(exc)
                row[f"lpips_{net}"] = None
        per_image.append(row)

    seconds, rays = render_test_images(loaded, chunk, score)
    results: dict[str, Any] = {}
    for key in ["psnr", "ssim", "ms_ssim", "dssim"] + [f"lpips_{n}" for n in lpips_nets]:
        mean, std = _mean_std([r.get(key) for r in per_image])
        results[key] = mean
        results[f"{key}_std"] = std
    model_bytes = sum(p.numel() * p.element_size() for p in loaded.pipeline.model.parameters())
    results["model_bytes"] = model_bytes
    results["model_bytes_dense"] = model_bytes
    results["num_rays_per_sec"] = rays / seconds if seconds > 0 else None
    results["fps"] = len(per_image) / seconds if seconds > 0 else None
    if extra_results:
        results.update(extra_results)
    out = {
        "experiment_name": loaded.config.data.name,
        "method_name": loaded.config.method_name,
        "scene": str(loaded.config.data),
        "checkpoint": str(loaded.checkpoint),
        "steps": loaded.step,
        "train_seconds": loaded.train_seconds,
        "device": str(dm.device),
        "num_images": len(per_image),
        "results": results,
        "lpips_unavailable": unavailable,
        "images": per_image,
    }
    return out


def write_eval(result: dict[str, Any], path: Path) -> None:
    atomic_write_text(path, json.dumps(result, indent=2, allow_nan=False) + "\n")
