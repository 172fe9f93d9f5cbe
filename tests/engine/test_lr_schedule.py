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
