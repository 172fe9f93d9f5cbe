"""The occlusion loss (FreeNeRF): the density in the first part of each ray's sampled interval, per ray over its
sample count. Checked on a medium whose density is known in closed form."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from darenerf_plugin.configs.checks import config_problems


def _slab_model(make_model, front: float, back: float, weight: float, fraction: float):
    """Dense planes, relu density: sigma = 2 * front for x < -0.5 and 2 * back for x > -0.5 (one XY plane pair times
    a Z line of ones; 64^3 voxels so that a few samples do not decide the value)."""
    model = make_model(planes="dense", density_activation="relu", distance_scale=25.0, init_voxels=64**3)
    model.config = dataclasses.replace(model.config, occlusion_weight=weight, occlusion_fraction=fraction)
    with torch.no_grad():
        for t in list(model.field.planes.texels)[:3] + list(model.field.lines.texels)[:3]:
            t.zero_()
        plane = model.field.planes.texels[0]
        w = plane.shape[-1]
        plane[..., : w // 4] = front
        plane[..., w // 4:] = back
        model.field.lines.texels[0].fill_(1.0)
    return model


def _rays(batch_of):
    o = torch.tensor([[-3.0, 0.1, 0.2], [-3.0, -0.3, 0.5], [-3.0, 0.7, -0.6]])
    d = torch.tensor([[1.0, 0.0, 0.0]] * 3)
    return batch_of(o, d)


def test_occlusion_loss_golden(make_model, batch_of):
    # rays along +x enter the box at x = -1 and leave at x = 1; the front 10 % is x in [-1, -0.8), where
    # sigma = 2 * 0.3; the ray's sample count is the grid rule's over the box diagonal
    model = _slab_model(make_model, front=0.3, back=0.05, weight=1.0, fraction=0.1)
    out = model(_rays(batch_of), jitter=False)
    step, n = model._step_and_samples()
    expected = 2 * 0.3 * (0.2 / step) / n
    assert out["_occlusion"].shape == (3,)
    assert torch.allclose(out["_occlusion"], torch.full((3,), expected), rtol=0.1), (out["_occlusion"], expected)
    loss = model.losses(out, dataclasses.replace(_rays(batch_of), rgb=torch.zeros(3, 3)), 1.0)["occlusion"]
    assert loss.reduction == "ray_mean"
    assert float(loss.value) == pytest.approx(float(out["_occlusion"].mean()))


def test_occlusion_loss_ignores_density_behind_the_front(make_model, batch_of):
    # all density lies beyond x = -0.5, behind the first 10 % of the rays: the loss is exactly 0 and has no gradient,
    # while the rendering still sees the medium
    model = _slab_model(make_model, front=0.0, back=0.5, weight=1.0, fraction=0.1)
    out = model(_rays(batch_of), jitter=False)
    assert torch.equal(out["_occlusion"], torch.zeros(3))
    assert float(out["accumulation"].min()) > 0.9
    # covering the whole interval, the loss counts the medium: 2 * 0.5 over the back three quarters of the ray
    whole = _slab_model(make_model, front=0.0, back=0.5, weight=1.0, fraction=1.0)
    out = whole(_rays(batch_of), jitter=False)
    step, n = whole._step_and_samples()
    assert torch.allclose(out["_occlusion"], torch.full((3,), 2 * 0.5 * (1.5 / step) / n), rtol=0.05)


def test_occlusion_loss_off_by_default(make_model, batch_of):
    model = make_model()
    out = model(_rays(batch_of), jitter=False)
    assert "_occlusion" not in out
    assert "occlusion" not in model.losses(out, dataclasses.replace(_rays(batch_of), rgb=torch.zeros(3, 3)), 1.0)


@pytest.mark.parametrize("field, value", [("occlusion_weight", -1.0), ("occlusion_fraction", 0.0),
                                          ("occlusion_fraction", 1.5), ("occlusion_warmup", -0.1),
                                          ("occlusion_warmup", 1.5), ("occlusion_fraction_start", 0.0)])
def test_occlusion_settings_checked(make_model, field, value):
    cfg = dataclasses.replace(make_model().config, **{field: value})
    assert any(field.replace("_", "-") in p for p in config_problems(cfg)), list(config_problems(cfg))


def test_occlusion_warmup_recedes_from_the_start_share(make_model):
    # max_steps = 10: a warm-up of 0.5 spans 4.5 steps; the share falls linearly from 0.5 to 0.1 over them
    model = make_model()
    model.config = dataclasses.replace(model.config, occlusion_weight=1.0, occlusion_fraction=0.1,
                                       occlusion_warmup=0.5, occlusion_fraction_start=0.5)
    assert [model.occlusion_fraction(s) for s in (0, 3, 4, 5, 9)] == pytest.approx(
        [0.5, 0.5 - 0.4 * 3 / 4.5, 0.5 - 0.4 * 4 / 4.5, 0.1, 0.1])
    model.config = dataclasses.replace(model.config, occlusion_warmup=0.0)
    assert [model.occlusion_fraction(s) for s in (0, 5)] == [0.1, 0.1]  # off: FreeNeRF's fixed share


def test_occlusion_warmup_moves_the_front_the_loss_sees(make_model, batch_of):
    # the slab's back medium (x > -0.5, 2 * 0.5) lies behind the first 10 % of the rays; at step 0 of a warm-up
    # from 60 % the front reaches x = 0.2 and covers x in [-0.5, 0.2) of it, at the warm-up's end the loss is 0
    model = _slab_model(make_model, front=0.0, back=0.5, weight=1.0, fraction=0.1)
    model.config = dataclasses.replace(model.config, occlusion_warmup=0.5, occlusion_fraction_start=0.6)
    step, n = model._step_and_samples()
    model.before_step(0)
    out = model(_rays(batch_of), jitter=False)
    assert torch.allclose(out["_occlusion"], torch.full((3,), 2 * 0.5 * (0.7 / step) / n), rtol=0.1)
    model.before_step(5)
    assert torch.equal(model(_rays(batch_of), jitter=False)["_occlusion"], torch.zeros(3))
    assert any("from 60%" in c[1] for c in model.components() if c[0] == "occlusion loss")


def test_occlusion_warmup_needs_the_occlusion_loss(make_model):
    # a warm-up of a loss that is off would change nothing: refused by name, accepted once the loss is on
    cfg = dataclasses.replace(make_model().config, occlusion_weight=0.0, occlusion_warmup=0.2)
    assert [p for p in config_problems(cfg) if "occlusion-warmup" in p], list(config_problems(cfg))
    cfg = dataclasses.replace(cfg, occlusion_weight=0.01)
    assert not [p for p in config_problems(cfg) if "occlusion" in p], list(config_problems(cfg))
