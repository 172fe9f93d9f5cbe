"""The view-direction warm-up of the radiance model: the colour MLP's direction is scaled by the run's progress."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from darenerf_plugin.configs.checks import config_problems


def _recorded_dirs(model, rays):
    """The view directions the field's colour call receives for one training render."""
    seen = []
    color = model.field.color

    def spy(state, x, t, d):
        seen.append(d.detach().clone())
        return color(state, x, t, d)

    model.field.color = spy
    model(rays)
    model.field.color = color
    return torch.cat(seen)


def test_scale_ramps_over_the_share_of_the_run(make_model):
    model = make_model()  # max_steps = 10
    assert [model.view_scale(s) for s in (0, 3, 9)] == [1.0, 1.0, 1.0]  # off: the full direction always
    model.config = dataclasses.replace(model.config, view_warmup=0.5)  # over 4.5 of the 9 steps after step 0
    assert [model.view_scale(s) for s in (0, 3, 4, 5, 9)] == pytest.approx([0.0, 2 / 3, 8 / 9, 1.0, 1.0])
    model.config = dataclasses.replace(model.config, view_warmup=1.0)  # the full direction at the last step
    assert [model.view_scale(s) for s in (0, 3, 8, 9)] == pytest.approx([0.0, 1 / 3, 8 / 9, 1.0])


def test_colour_sees_the_scaled_direction(make_model, batch_of):
    o = torch.tensor([[-3.0, 0.1, 0.2], [0.3, -3.0, 0.5]])
    rays = batch_of(o, torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    model = make_model()
    model.config = dataclasses.replace(model.config, view_warmup=0.5)
    unit = _recorded_dirs(model, rays)  # a model not driven by the trainer renders with the full direction
    torch.testing.assert_close(unit.norm(dim=-1), torch.ones(len(unit)))
    model.before_step(0)
    assert float(_recorded_dirs(model, rays).abs().max()) == 0.0  # view-independent colour at the start
    model.before_step(3)
    torch.testing.assert_close(_recorded_dirs(model, rays), 2 / 3 * unit)
    model.before_step(7)
    torch.testing.assert_close(_recorded_dirs(model, rays), unit)
    assert any(c[0] == "view warm-up" for c in model.components())


@pytest.mark.parametrize("bad", [-0.1, 1.5])
def test_share_outside_the_run_is_refused(make_model, bad):
    cfg = dataclasses.replace(make_model().config, view_warmup=bad)
    assert any("view-warmup" in p for p in config_problems(cfg))
