"""The Adam-step diagnostic (benchmarks/diag_adam_steps.py): after one training step Adam's moments give back the
step just taken (m_hat = g, v_hat = g^2), so its decoded-plane step must equal the change of the decoded planes
that step made, band by band for DTCWT planes (the inverse transform is linear) and texel by texel for dense ones;
a frozen band makes no step."""

import dataclasses

import pytest
import torch

from darenerf_plugin.cli.train import build_config
from darenerf_plugin.engine.trainer import Trainer


def _one_step(scene, out, method, *extra):
    cfg = build_config(method, ["--data", str(scene), "--output-dir", str(out), "--max-steps", "1",
                                "--datamanager.batch-size", "128", "--keep-optimizer-states", "1", *extra])
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=12**3, final_voxels=12**3, upsample_steps=(),
                                         time_init=4, time_final=4)
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=())
    cfg.eval_images = 1
    trainer = Trainer(cfg, quiet=True)
    with torch.no_grad():
        before = [p.clone() for p in trainer.model.field.planes.decode()]
    trainer.train()
    planes = trainer.model.field.planes
    with torch.no_grad():
        after = planes.decode()
    change = torch.cat([(a - b).reshape(-1) for a, b in zip(after, before)])
    eps = cfg.optim.eps
    grads = ({"lowpass": list(planes.lowpass), "subbands": [h for hs in planes.highpass for h in hs]}
             if hasattr(planes, "lowpass") else {"texels": list(planes.texels)})
    fractions = {}
    for band, ps in grads.items():  # Adam's first step over the rate: |g| / (|g| + eps), where |g| > eps
        g = torch.cat([p.grad.reshape(-1).abs() for p in ps])
        fractions[band] = float((g / (g + eps))[g > eps].mean())
    return out, float(change.detach().double().pow(2).mean().sqrt()), fractions


@pytest.mark.parametrize("method", ["darenerf", "hexplane"])
def test_decoded_step_equals_the_change_of_the_planes(method, dynamic_scene, tmp_path, load_benchmark):
    diag = load_benchmark("diag_adam_steps")
    run, rms, fractions = _one_step(dynamic_scene, tmp_path / method, method)
    res = diag.plane_steps(run)
    assert res["decoded_step_rms_total"] == pytest.approx(rms, rel=1e-4)
    assert set(res["bands"]) == ({"lowpass", "subbands"} if method == "darenerf" else {"texels"})
    for name, band in res["bands"].items():
        assert band["step_fraction_where_active"] == pytest.approx(fractions[name], rel=1e-4)
    if method == "darenerf":
        b = res["bands"]
        assert b["lowpass"]["decoded_step_rms"] > 0 and b["subbands"]["decoded_step_rms"] > 0
        assert b["subbands"]["coefficients"] == 3 * b["lowpass"]["coefficients"]  # 12 quarter-size maps per plane


def test_a_band_at_rate_zero_makes_no_step(dynamic_scene, tmp_path, load_benchmark):
    diag = load_benchmark("diag_adam_steps")
    run, rms, _ = _one_step(dynamic_scene, tmp_path / "frozen", "darenerf", "--optim.highpass-lr-scale", "0")
    b = diag.plane_steps(run)["bands"]
    assert b["subbands"]["decoded_step_rms"] == 0.0
    assert b["lowpass"]["decoded_step_rms"] == pytest.approx(rms, rel=1e-4)
