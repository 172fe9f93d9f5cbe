"""The one evaluation path: render test images by id, score them, and average them.

Everything that measures test images goes through :func:`evaluate_images`: ``darenerf-eval`` (all images, every
metric), the trainer's periodic test PSNR (a few evenly spaced images, PSNR only), the report (a subset per
checkpoint), the compressed-model check and ``darenerf-render`` (no metric, only the images), as nerfstudio's
``get_average_eval_image_metrics`` serves both its trainer and ``ns-eval``.

Non-finite renders are never dropped: an image whose render holds NaN or infinity gets ``null`` metrics, it is
counted in ``num_nonfinite``, and the mean of every metric over a set holding it is ``null`` too (a mean over
the images that happened to stay finite would report a better model than the one trained). ``darenerf-eval``
then exits with status 3. Standard deviations are sample deviations (``torch.std_mean``, as ``ns-eval``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

from darenerf_plugin.eval import metrics
from darenerf_plugin.eval.lpips import LPIPSUnavailable, lpips_distance
from darenerf_plugin.utils.io import atomic_write_text
from darenerf_plugin.utils.sizes import dense_model_bytes

LPIPS_NETS = ("alex", "vgg")
IMAGE_METRICS = ("psnr", "ssim", "ms_ssim", "dssim")
"""Every image metric besides LPIPS (``lpips_<net>`` for each backbone in :data:`LPIPS_NETS`)."""
ALL_METRICS = IMAGE_METRICS + tuple(f"lpips_{n}" for n in LPIPS_NETS)


def evenly_spaced(total: int, n: int | None) -> list[int]:
    """``n`` evenly spaced image indices out of ``total``, first and last included (all when n is None or
    >= total)."""
    if total <= 0:
        return []
    n = total if n is None else max(1, min(n, total))
    return sorted({round(i * (total - 1) / max(n - 1, 1)) for i in range(n)})


def paper_lpips_net(family: str) -> str:
    """The LPIPS backbone the paper reports for a dataset family (supplementary E: VGG on D-NeRF, AlexNet on
    Plenoptic video; the static sets follow TensoRF, which lists AlexNet first)."""
    return "vgg" if family == "dnerf" else "alex"


def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (``torch.std_mean``, Bessel-corrected, as ns-eval) of ``values``.

    None when any value is missing or not finite (the mean of a set with an undefined member is undefined); the
    deviation is None for fewer than two values.
    """
    if not values or any(v is None or not math.isfinite(v) for v in values):
        return None, None
    t = torch.tensor(values, dtype=torch.float64)
    if len(values) == 1:
        return float(t[0]), None
    std, mean = torch.std_mean(t)
    return float(mean), float(std)


@dataclasses.dataclass
class ImageEvaluation:
    """What :func:`evaluate_images` measured.

    Attributes:
        rows: one dict per image, in ``ids`` order: ``id``, ``name``, ``finite`` (the render holds no NaN or
            infinity) and one value per metric (None where the render was not finite or LPIPS was unavailable).
        metrics: the metric keys of the rows.
        render_seconds: time spent rendering (synchronised on CUDA), excluding scoring.
        metric_seconds: time spent scoring.
        rays: rays rendered.
        lpips_unavailable: backbone -> why its LPIPS is null.
    """

    rows: list[dict[str, Any]]
    metrics: tuple[str, ...]
    render_seconds: float
    metric_seconds: float
    rays: int
    lpips_unavailable: dict[str, str]

    @property
    def num_nonfinite(self) -> int:
        return sum(not r["finite"] for r in self.rows)

    def select(self, ids: Sequence[int] | None) -> list[dict[str, Any]]:
        keep = None if ids is None else set(ids)
        return [r for r in self.rows if keep is None or r["id"] in keep]

    def means(self, ids: Sequence[int] | None = None) -> dict[str, float | None]:
        """Mean of every metric over the images ``ids`` (all when None); see :func:`mean_std`."""
        rows = self.select(ids)
        return {k: mean_std([r[k] for r in rows])[0] for k in self.metrics}

    def summary(self, ids: Sequence[int] | None = None) -> dict[str, Any]:
        """``<metric>`` and ``<metric>_std`` for every metric, ``num_nonfinite``, ``num_rays_per_sec`` and
        ``fps`` (ns-eval's keys)."""
        rows = self.select(ids)
        out: dict[str, Any] = {}
        for k in self.metrics:
            out[k], out[f"{k}_std"] = mean_std([r[k] for r in rows])
        out["num_nonfinite"] = sum(not r["finite"] for r in rows)
        s = self.render_seconds
        out["num_rays_per_sec"] = self.rays / s if s > 0 else None
        out["fps"] = len(self.rows) / s if s > 0 else None
        return out


def score_image(pred: Tensor, gt: Tensor, keys: Sequence[str], unavailable: dict[str, str]) -> dict[str, Any]:
    """Metrics of one clamped render against its ground truth (both (H, W, 3) on the CPU)."""
    row: dict[str, Any] = {"finite": bool(torch.isfinite(pred).all())}
    ms = None
    for k in keys:
        if not row["finite"]:
            row[k] = None
        elif k == "psnr":
            row[k] = metrics.finite_or_none(metrics.psnr(pred, gt))
        elif k == "ssim":
            row[k] = float(metrics.ssim(pred, gt))
        elif k in ("ms_ssim", "dssim"):
            ms = float(metrics.ms_ssim(pred, gt)) if ms is None else ms
            row[k] = ms if k == "ms_ssim" else (1.0 - ms) / 2.0
        elif k.startswith("lpips_"):
            net = k.removeprefix("lpips_")
            row[k] = None
            if net not in unavailable:
                try:
                    row[k] = float(lpips_distance(pred, gt, net=net))
                except (LPIPSUnavailable, ValueError) as exc:
                    unavailable[net] = str(exc)
        else:
            raise ValueError(f"unknown metric {k!r}; known: {', '.join(ALL_METRICS)}")
    return row


@torch.no_grad()
def evaluate_images(model: Any, datamanager: Any, ids: Sequence[int] | None = None,
                    keys: Sequence[str] = ("psnr",), chunk: int = -1,
                    on_image: Callable[[int, Tensor, Tensor], None] | None = None,
                    on_outputs: Callable[[int, dict[str, Tensor], Tensor], None] | None = None,
                    progress: str | None = None) -> ImageEvaluation:
    """Render the test images ``ids`` (all when None) once each with ``model`` and score them.

    Args:
        model: a :class:`~darenerf_plugin.models.base.Model`; rendered in eval mode, its mode restored after.
        datamanager: provides ``num_eval_images()`` and ``eval_image(i) -> (rays, gt)``.
        ids: test image indices (see :func:`evenly_spaced`).
        keys: metrics to compute (a subset of :data:`ALL_METRICS`; empty for renders only).
        chunk: rays per rendering chunk.
        on_image: called as ``on_image(i, pred (H, W, 3), gt (H, W, 3))`` with the clamped render on the CPU.
        on_outputs: called as ``on_outputs(i, outputs, gt)`` with every flat output of the render (rgb, depth,
            accumulation; (H*W, ...) on the CPU), for writers of depth and opacity images.
        progress: a progress-bar label (None: no bar, e.g. inside the training loop's own bar).
    """
    from darenerf_plugin.utils.progress import track

    total = datamanager.num_eval_images()
    ids = list(range(total)) if ids is None else list(ids)
    names = getattr(getattr(datamanager, "test", None), "image_names", None)
    keys = tuple(keys)
    unavailable: dict[str, str] = {}
    rows: list[dict[str, Any]] = []
    render_s = metric_s = 0.0
    rays_n = 0
    was_training = model.training
    model.eval()
    try:
        for i in (ids if progress is None else track(ids, progress)):
            rays, gt = datamanager.eval_image(i)
            t0 = time.perf_counter()
            out = model.render(rays, chunk=chunk)
            pred = out["rgb"].view(gt.shape).clamp(0, 1)
            if pred.device.type == "cuda":
                torch.cuda.synchronize()
            t1 = time.perf_counter()
            pred = pred.cpu()
            render_s += t1 - t0
            rays_n += len(rays)
            row = {"id": i, "name": names[i] if names is not None else str(i)}
            row.update(score_image(pred, gt, keys, unavailable))
            rows.append(row)
            metric_s += time.perf_counter() - t1
            if on_image is not None:
                on_image(i, pred, gt)
            if on_outputs is not None:
                on_outputs(i, {k: v.cpu() for k, v in out.items() if isinstance(v, Tensor)}, gt)
    finally:
        model.train(was_training)
    return ImageEvaluation(rows, keys, render_s, metric_s, rays_n, unavailable)


def eval_json(loaded: Any, ev: ImageEvaluation, extra_results: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``darenerf-eval`` JSON of a loaded run (nerfstudio's ns-eval layout plus per-image values).

    ``results.lpips`` is the paper's backbone for the dataset family (:func:`paper_lpips_net`); ``lpips_alex`` and
    ``lpips_vgg`` are both there as well.
    """
    pipeline = loaded.pipeline
    results = ev.summary()
    net = paper_lpips_net(pipeline.train.family)
    results["lpips"], results["lpips_std"] = results.get(f"lpips_{net}"), results.get(f"lpips_{net}_std")
    dense = dense_model_bytes(pipeline.model)
    results["model_bytes"] = dense
    results["model_bytes_dense"] = dense
    if extra_results:
        results.update(extra_results)
    return {
        "experiment_name": loaded.config.data.name,
        "method_name": loaded.config.method_name,
        "scene": str(loaded.config.data),
        "checkpoint": str(loaded.checkpoint),
        "checkpoint_warnings": list(loaded.checkpoint_warnings),  # newer checkpoints passed over, and why
        "steps": loaded.step,
        "train_seconds": loaded.train_seconds,
        "device": str(pipeline.datamanager.device),
        "num_images": len(ev.rows),
        "lpips_net": net,
        "results": results,
        "lpips_unavailable": ev.lpips_unavailable,
        "images": [{k: v for k, v in r.items() if k != "id"} for r in ev.rows],
    }


def write_eval(result: dict[str, Any], path: Path) -> None:
    atomic_write_text(path, json.dumps(result, indent=2, allow_nan=False) + "\n")
