"""A training step split into passes of ``train_chunk`` rays accumulates the same gradient as one pass."""

import dataclasses

import pytest
import torch

from darenerf_plugin.launch import build_config
from darenerf_plugin.engine.trainer import Trainer
from tests.engine.test_train_smoke import micro


@pytest.mark.parametrize("method,kind,shared", [("tensorf", "static", True), ("darenerf", "dynamic", True),
                                                ("darenerf", "dynamic", False)])
def test_chunked_step_has_the_same_gradient(method, kind, shared, static_scene, dynamic_scene, tmp_path,
                                            monkeypatch):
    """shared: the passes share one decoded state (Model.prepare_passes), and one stacked pair table per group whose
    gradient goes back once; else each pass decodes and stacks its own."""
    from darenerf_plugin.fields import plane_field
    from darenerf_plugin.kernels import plane_sampling

    scene = dynamic_scene if kind == "dynamic" else static_scene
    cfg = micro(build_config(method, ["--data", str(scene)]), tmp_path / "run")
    cfg.datamanager.batch_size = 96
    trainer = Trainer(cfg, quiet=True)
    decodes = []
    prepare = trainer.model.field.prepare
    monkeypatch.setattr(trainer.model.field, "prepare", lambda: decodes.append(1) or prepare())
    stacked = []
    for module in (plane_field, plane_sampling):
        monkeypatch.setattr(module, "pair_table", lambda *a, f=module.pair_table: stacked.append(1) or f(*a))
    if not shared:
        monkeypatch.setattr(trainer.model, "prepare_passes", lambda: None)
    trainer.model.before_step(0)
    batch = trainer.datamanager.next_batch(0)
    grads, scalars = [], []
    for chunk in (0, 40):  # 40 + 40 + 16 rays: uneven passes
        trainer.config = dataclasses.replace(cfg, train_chunk=chunk)
        trainer.model.zero_grad(set_to_none=True)
        # the same per-ray jitter in both runs (drawn pass by pass from the same generator state)
        trainer.model._jitter_gen.manual_seed(123)
        decodes.clear()
        stacked.clear()
        losses, samples, ok = trainer._forward_backward(batch, 1.0)
        assert ok
        assert len(decodes) == (1 if chunk == 0 or shared else 3)
        # a table per group (density, appearance) per pass, or once for all the passes
        assert len(stacked) == (2 if chunk == 0 or shared else 6)
        grads.append({n: p.grad.clone() for n, p in trainer.model.named_parameters() if p.grad is not None})
        scalars.append(({k: float(v) for k, v in losses.items()}, samples))
    whole, chunked = grads
    assert whole.keys() == chunked.keys() and len(whole) > 4
    for name in whole:
        scale = float(whole[name].abs().max()) + 1e-12
        assert torch.allclose(whole[name], chunked[name], rtol=1e-4, atol=1e-5 * scale), name
    # losses (photometric mean, regularisers once) and sample counts agree too
    assert scalars[0][1] == scalars[1][1]
    assert scalars[0][0].keys() == scalars[1][0].keys()
    for k in scalars[0][0]:
        assert scalars[0][0][k] == pytest.approx(scalars[1][0][k], rel=1e-5), k


def test_per_ray_auxiliary_loss_has_the_same_gradient_in_uneven_passes(dynamic_scene, tmp_path, monkeypatch):
    """A loss a model adds is reduced as it declares: a per-ray term (here an opacity loss on every ray) covers
    all rays of the step whatever the passes, a per-step term counts once. Golden check of the reduction too:
    the step's per-ray value is the mean over the whole batch, the per-step value that of one evaluation."""
    from darenerf_plugin.models.base import per_step, ray_mean

    cfg = micro(build_config("hexplane", ["--data", str(dynamic_scene)]), tmp_path / "run")
    cfg.datamanager.batch_size = 96
    trainer = Trainer(cfg, quiet=True)
    model = trainer.model
    plain = model.losses
    seen = []

    def losses(out, batch, scale):
        terms = dict(plain(out, batch, scale))
        terms["opacity"] = ray_mean(((out["accumulation"] - 0.5) ** 2).mean())
        terms["bias_l2"] = per_step(sum(p.square().sum() for p in model.field.mlp.parameters()) * 1e-3)
        seen.append(((out["accumulation"].detach() - 0.5) ** 2).sum())
        return terms

    monkeypatch.setattr(model, "losses", losses)
    model.before_step(0)
    batch = trainer.datamanager.next_batch(0)
    grads, values = [], []
    for chunk in (0, 40):  # 40 + 40 + 16 rays
        trainer.config = dataclasses.replace(cfg, train_chunk=chunk)
        model.zero_grad(set_to_none=True)
        model._jitter_gen.manual_seed(7)
        seen.clear()
        out, _, ok = trainer._forward_backward(batch, 1.0)
        assert ok and len(seen) == (1 if chunk == 0 else 3)
        assert float(out["opacity"]) == pytest.approx(float(sum(seen)) / len(batch), rel=1e-5)
        grads.append({n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None})
        values.append({k: float(v) for k, v in out.items()})
    whole, chunked = grads
    assert whole.keys() == chunked.keys()
    for name in whole:
        scale = float(whole[name].abs().max()) + 1e-12
        assert torch.allclose(whole[name], chunked[name], rtol=1e-4, atol=1e-5 * scale), name
    for k in values[0]:
        assert values[0][k] == pytest.approx(values[1][k], rel=1e-5), k
