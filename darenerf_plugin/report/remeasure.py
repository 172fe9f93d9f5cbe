"""Bring a stored report entry's model-file sizes to today's file settings without retraining.

A masked variant's sizes come from the model file ``darenerf-export`` would write, so they depend on how that file
is written (its format version and bit depths, :func:`~darenerf_plugin.export.evaluation.file_settings`). When the
defaults change, the trained model has not: every evaluation whose checkpoint is still on disk is re-encoded under
the current settings (its images are not re-rendered: the PSNR is the trained model's either way); one whose
checkpoint is gone (the trainer keeps the last few) loses its size rather than keep one measured under other
settings, and says why in ``compressed_error``.
"""

from __future__ import annotations

import gc
from collections.abc import Callable
from pathlib import Path
from typing import Any

from darenerf_plugin.export.evaluation import file_settings
from darenerf_plugin.report import evaluation as ev

GONE = "measured under other model-file settings; its checkpoint is no longer kept (--rerun measures it again)"


def differs_in_file_only(diff: list[str]) -> bool:
    """Whether fingerprint differences (``diff_paths``) are all in how the model file is written."""
    return bool(diff) and all(d == "model_file" or d.startswith("model_file.") for d in diff)


def remeasure_model_files(entry: dict[str, Any], run_dir: Path, device: str,
                          say: Callable[[str], None] = lambda _line: None) -> tuple[int, int]:
    """Re-encode the model file of every evaluation of ``entry`` that measured one, in place; returns (re-measured,
    dropped). Evaluations without a size (dense variants, ``compressed: none``) are left as they are."""
    from darenerf_plugin.engine.loading import load_run

    now = file_settings()
    done = dropped = 0
    for rec in entry["evaluations"]:
        if rec.get("compressed_bytes") is None and rec.get("model_file") is None:
            continue
        if rec.get("model_file") == now:
            continue
        path = run_dir / rec["checkpoint"] if rec.get("checkpoint") else None
        if path is None or not path.is_file():
            rec.update(compressed_bytes=None, model_file=None, compressed_error=GONE)
            dropped += 1
            continue
        loaded = load_run(run_dir, device=device, checkpoint=path)
        old = rec.get("compressed_bytes")
        comp, err = ev.compressed_bytes(loaded.pipeline.model, loaded.config)
        rec.update(compressed_bytes=comp, compressed_error=err, model_file=now if comp is not None else None)
        say(f"step {rec['step']}: model file {_mb(old)} -> {_mb(comp)} MB")
        del loaded
        gc.collect()
        done += 1
    return done, dropped


def _mb(n: int | None) -> str:
    return "n/a" if n is None else f"{n / 1e6:.3f}"
