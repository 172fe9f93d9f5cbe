"""MS-SSIM's per-scale weights, pinned by reference values that run without pytorch_msssim.

The values were computed with pytorch_msssim 1.0.0 (``ms_ssim(x, y, data_range=1, size_average=True)`` on the
float64 NCHW tensors of the pairs below); the live comparison with the package is in test_metrics.py. Swapping or
reordering the weights (Wang, Simoncelli & Bovik 2003: 0.0448, 0.2856, 0.3001, 0.2363, 0.1333) moves these values
by 6e-3 to 2e-2, far beyond the tolerance.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from darenerf_plugin.eval import metrics

_spec = importlib.util.spec_from_file_location("_metric_images", Path(__file__).with_name("test_metrics.py"))
_images = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_images)  # the deterministic image pairs of test_metrics.py

REFERENCE = [("structured", 176, 203, 0.9639716179849455), ("random", 161, 200, 0.9045468584210793)]


def test_weights_are_the_published_ones():
    assert metrics.MS_SSIM_WEIGHTS == (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)


@pytest.mark.parametrize(("kind", "h", "w", "expected"), REFERENCE)
def test_ms_ssim_equals_stored_pytorch_msssim_values(kind, h, w, expected):
    a, b = (_images._structured if kind == "structured" else _images._random)(h, w, seed=h + w)
    value = metrics.ms_ssim(_images._t(b), _images._t(a)).item()
    assert value == pytest.approx(expected, abs=2e-6)


@pytest.mark.parametrize(("kind", "h", "w", "expected"), REFERENCE)
def test_reordered_weights_miss_the_reference(kind, h, w, expected, monkeypatch):
    monkeypatch.setattr(metrics, "MS_SSIM_WEIGHTS", tuple(reversed(metrics.MS_SSIM_WEIGHTS)))
    a, b = (_images._structured if kind == "structured" else _images._random)(h, w, seed=h + w)
    assert abs(metrics.ms_ssim(_images._t(b), _images._t(a)).item() - expected) > 1e-3
