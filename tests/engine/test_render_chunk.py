"""Automatic rendering chunks: sized by the samples per ray on CPU, fixed on CUDA, and the same image as any
explicit chunk."""

import pytest
import torch

from darenerf_plugin.cli.train import build_config
from darenerf_plugin.engine.pipeline import Pipeline
from darenerf_plugin.models import base


def _pipeline(scene, tmp_path):
    cfg = build_config("hexplane", ["--data", str(scene), "--output-dir", str(tmp_path / "run"), "--threads", "1",
                                    "--model.grid.init-voxels", "4096", "--model.grid.time-init", "4"])
    return Pipeline(cfg, torch.device("cpu"))


def test_automatic_chunk_follows_the_samples_per_ray(dynamic_scene, tmp_path):
    model = _pipeline(dynamic_scene, tmp_path).model
    spr = model.samples_per_ray()
    assert spr and spr > 0
    assert model.render_chunk(torch.device("cpu")) == max(64, base.AUTO_RENDER_SAMPLES // spr)
    assert model.render_chunk(torch.device("cuda")) == base.CUDA_RENDER_CHUNK


def test_automatic_chunk_renders_the_same_image(dynamic_scene, tmp_path):
    pipe = _pipeline(dynamic_scene, tmp_path)
    model, dm = pipe.model, pipe.datamanager
    model.eval()
    rays, _ = dm.eval_image(0)
    auto = model.render(rays)  # default: automatic
    one = model.render(rays, chunk=len(rays))
    small = model.render(rays, chunk=7)
    for k in ("rgb", "depth", "accumulation"):
        torch.testing.assert_close(auto[k], one[k], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(small[k], one[k], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="chunk must be -1 .automatic. or a ray count >= 1, got 0"):
        model.render(rays, chunk=0)
