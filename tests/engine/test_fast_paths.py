"""The GPU fast paths, exercised on CPU: training images held on the device give the same batches as the host
gather; bf16 autocast of the forward pass trains and stays close to fp32; the per-step rate is reported."""

from __future__ import annotations

import json

import torch

from darenerf_plugin.engine.pipeline import Pipeline
from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.launch import build_config

SMALL = ["--preset", "quick", "--max-steps", "6", "--threads", "1", "--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096",
         "--model.grid.final-voxels", "4096", "--eval-images", "1", "--log-every", "1", "--checkpoint-every", "100"]


def _batches(scene, tmp_path, mode: str):
    cfg = build_config("hexplane", ["--data", str(scene), "--output-dir", str(tmp_path / mode), *SMALL,
                                    "--datamanager.images-on-device", mode, "--datamanager.background", "random"])
    pipe = Pipeline(cfg, torch.device("cpu"), training=True)
    pipe.datamanager.prepare()
    pipe.datamanager.seed(7)
    return pipe, [pipe.datamanager.next_batch(s) for s in range(3)]


def test_images_held_on_the_device_give_the_host_batches(dynamic_scene, tmp_path):
    on, got = _batches(dynamic_scene, tmp_path, "on")
    off, ref = _batches(dynamic_scene, tmp_path, "off")
    assert on.datamanager._resident is not None and off.datamanager._resident is None
    assert any(n[0] == "training images" and "as uint8" in n[1] for n in on.datamanager.notes)
    for a, b in zip(got, ref):
        for k in ("origins", "dirs", "times", "rgb", "background"):
            assert torch.equal(getattr(a, k), getattr(b, k)), k
    assert float(got[0].rgb.std()) > 0  # real pixels (alpha-composited on random backgrounds), not zeros


def _train(scene, tmp_path, name, *extra):
    cfg = build_config("hexplane", ["--data", str(scene), "--output-dir", str(tmp_path / name), *SMALL, *extra])
    tr = Trainer(cfg, quiet=True)
    tr.train()
    lines = [json.loads(x) for x in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]
    return tr, [m for m in lines if "loss" in m]


def test_bf16_autocast_trains_close_to_fp32(dynamic_scene, tmp_path):
    fp32, m32 = _train(dynamic_scene, tmp_path, "fp32", "--mixed-precision", "off")
    bf16, m16 = _train(dynamic_scene, tmp_path, "bf16", "--mixed-precision", "bf16")
    assert all(torch.isfinite(torch.tensor(m["loss"])) for m in m16) and len(m16) == 6
    assert all(m["rays_per_sec"] > 0 for m in m16)
    a, b = fp32.model.state_dict(), bf16.model.state_dict()
    diffs = {k: float((a[k].float() - b[k].float()).abs().max()) for k in a if a[k].is_floating_point()}
    assert max(diffs.values()) > 0, "autocast did not engage"
    for k, v in bf16.model.named_parameters():
        assert v.dtype == torch.float32, k  # master weights stay fp32
    # the same run to bf16 round-off: each step's loss within a few percent
    for x, y in zip(m32, m16):
        assert abs(x["loss"] - y["loss"]) <= 0.05 * x["loss"] + 1e-4, (x["loss"], y["loss"])


def test_auto_precision_is_bf16_on_cuda_and_fp32_on_any_cpu(monkeypatch):
    from darenerf_plugin.engine import precision

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    monkeypatch.setattr(precision, "bf16_instructions", lambda: ("avx512_bf16",))
    assert precision.resolve("auto", cpu) == (False, "auto on CPU: fp32; this CPU computes bf16 (avx512_bf16): "
                                                     "--mixed-precision bf16 may be faster here (BENCHMARKS.md, "
                                                     "bf16 autocast)")
    assert precision.resolve("bf16", cpu)[0]
    monkeypatch.setattr(precision, "bf16_instructions", lambda: ())
    on, why = precision.resolve("auto", cpu)
    assert not on and "no bf16 instructions" in why
    assert precision.resolve("auto", cuda)[0] and precision.resolve("bf16", cpu)[0]
    assert not precision.resolve("off", cuda)[0]


def test_the_cpus_bf16_instructions_are_read_from_its_flags(monkeypatch, tmp_path):
    from pathlib import Path

    from darenerf_plugin.utils import cpu

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_tile amx_bf16\n\n"
                    "processor\t: 1\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16 amx_tile amx_bf16\n")
    real = Path.read_text
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: real(info) if str(self) == "/proc/cpuinfo"
                        else real(self, *a, **k))
    cpu.bf16_instructions.cache_clear()
    try:
        assert cpu.bf16_instructions() == ("amx_bf16", "amx_tile", "avx512_bf16")
        info.write_text("flags\t\t: fpu sse2 avx2\n")
        cpu.bf16_instructions.cache_clear()
        assert cpu.bf16_instructions() == ()
    finally:
        cpu.bf16_instructions.cache_clear()
