"""The learning-rate schedule through a real training run: TensoRF restarts its decay at each upsampling
(lr_upsample_reset), HexPlane keeps following the global decay."""

from __future__ import annotations

import dataclasses

import pytest

from darenerf_plugin.launch import build_config
from darenerf_plugin.engine.trainer import Trainer

STEPS = 8
UPSAMPLE = 4


def _lrs(method: str, scene, out) -> list[dict[str, float]]:
    cfg = build_config(method, ["--data", str(scene)])
    cfg.output_dir = out
    cfg.max_steps = STEPS
    cfg.datamanager.batch_size = 32
    cfg.log_every = STEPS
    cfg.checkpoint_every = 10**6
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=12**3, final_voxels=16**3,
                                         upsample_steps=(UPSAMPLE,), time_init=4, time_final=6)
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=())
    cfg.optim.lr_grid, cfg.optim.lr_net, cfg.optim.lr_decay_ratio = 0.02, 1e-3, 0.1
    seen: list[dict[str, float]] = []
    trainer = Trainer(cfg, quiet=True)
    trainer.on_step = lambda tr, step: seen.append({g["name"]: g["lr"] for g in tr.optimizer.param_groups})
    trainer.train()
    return seen


@pytest.mark.parametrize(("method", "kind"), [("tensorf", "static"), ("darenerf", "static"),
                                              ("hexplane", "dynamic"), ("darenerf", "dynamic")])
def test_learning_rate_reset_on_upsampling_follows_the_baseline(method, kind, static_scene, dynamic_scene, tmp_path):
    scene = static_scene if kind == "static" else dynamic_scene
    lrs = _lrs(method, scene, tmp_path / "run")
    assert len(lrs) == STEPS
    resets = kind == "static"  # TensoRF (and DaReNeRF's static variant, which follows it) resets; HexPlane not
    for s, lr in enumerate(lrs):  # lrs[s] is the rate step s trained with
        start = UPSAMPLE if (resets and s >= UPSAMPLE) else 0
        factor = 0.1 ** ((s - start) / STEPS)
        assert lr["grid"] == pytest.approx(0.02 * factor, rel=1e-9), (s, lr)
        assert lr["net"] == pytest.approx(1e-3 * factor, rel=1e-9), (s, lr)
    # the upsampling step itself: back to the initial rate only with the reset
    assert (lrs[UPSAMPLE]["grid"] == pytest.approx(0.02)) == resets


@pytest.mark.parametrize("low_scale, high_scale", [(0.25, 1.0), (1.0, 0.25), (0.5, 0.1)])
@pytest.mark.parametrize("kind", ["static", "dynamic"])
def test_band_learning_rate_scales(kind, low_scale, high_scale, static_scene, dynamic_scene, tmp_path):
    """--optim.lowpass-lr-scale / --optim.highpass-lr-scale: the DTCWT lowpass and oriented-subband coefficients
    train at lr_grid x their scale (Adam's first step moves each by exactly its rate), dense lines at lr_grid; a
    band at scale 1 joins the grid group, and both at 1 keep one grid group in the planes' registration order, so
    checkpoints written before the split still resume."""
    import torch

    from darenerf_plugin.engine.optim import build_optimizer

    scene = static_scene if kind == "static" else dynamic_scene
    cfg = build_config("darenerf", ["--data", str(scene), "--optim.lowpass-lr-scale", str(low_scale),
                                    "--optim.highpass-lr-scale", str(high_scale)])
    cfg.output_dir = tmp_path / "run"
    cfg.max_steps, cfg.datamanager.batch_size, cfg.log_every, cfg.checkpoint_every = 1, 64, 1, 10**6
    cfg.optim.lr_grid = 0.02
    trainer = Trainer(cfg, quiet=True)
    field = trainer.model.field
    rates = {g["name"]: g["lr"] for g in trainer.optimizer.param_groups}
    # the grid group holds what is left at lr_grid (dense lines, a band at scale 1); it is left out when empty
    left_in_grid = kind == "static" or low_scale == 1 or high_scale == 1
    expected = {"net"} | ({"grid"} if left_in_grid else set())
    expected |= ({"grid_lowpass"} if low_scale != 1 else set()) | ({"grid_highpass"} if high_scale != 1 else set())
    assert set(rates) == expected
    assert rates.get("grid", 0.02) == pytest.approx(0.02)
    low = list(field.planes.lowpass)
    high = [h for hs in field.planes.highpass for h in hs]
    lines = list(field.lines.parameters()) if field.lines is not None else []
    assert (len(lines) > 0) == (kind == "static")
    bands = [(0.02 * low_scale, low), (0.02 * high_scale, high)] + ([(0.02, lines)] if lines else [])
    before = [[p.detach().clone() for p in ps] for _, ps in bands]
    trainer.train()
    eps = cfg.optim.eps
    for (rate, ps), old in zip(bands, before):
        # Adam's first step: -lr g / (|g| + eps) per coefficient (bias corrections cancel)
        step = torch.cat([(p.detach() - b).reshape(-1) for p, b in zip(ps, old)])
        g = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1) for p in ps])
        expected = -rate * g / (g.abs() + eps)
        assert float(expected.abs().max()) > 0.5 * rate
        torch.testing.assert_close(step, expected, atol=1e-6 * rate + 1e-7, rtol=1e-4)
    cfg.optim.lowpass_lr_scale = cfg.optim.highpass_lr_scale = 1.0
    groups = build_optimizer(cfg.optim, trainer.model.param_groups()).param_groups
    assert [g["name"] for g in groups] == ["grid", "net"]
    registered = list(field.planes.parameters()) + lines
    assert [id(p) for p in groups[0]["params"]] == [id(p) for p in registered]
