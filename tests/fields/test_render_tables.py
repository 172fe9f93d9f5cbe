"""The field keeps its stacked plane tables in the state only without gradients (a render's chunks share them);
the sampled values are the same either way."""

import pytest
import torch

from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.models.base import ModelContext
from darenerf_plugin.models.radiance import GridScheduleConfig, RadianceModelConfig


@pytest.mark.parametrize("dynamic", [True, False])
def test_tables_are_kept_without_gradients_only(dynamic):
    torch.manual_seed(0)
    cfg = RadianceModelConfig(field=PlaneFieldConfig(density_components=(4, 4, 4), app_components=(6, 6, 6)),
                              grid=GridScheduleConfig(init_voxels=12**3, upsample_steps=(), time_init=5))
    ctx = ModelContext(scene_box=((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), near=0.0, far=10.0, ndc=False,
                       dynamic=dynamic, num_times=10 if dynamic else 1, max_steps=10)
    field = cfg.setup(context=ctx).field
    x = torch.rand(500, 3) * 2 - 1
    t = torch.rand(500, 1) * 2 - 1 if dynamic else None
    d = torch.nn.functional.normalize(torch.randn(500, 3), dim=-1)

    state = field.prepare()
    sigma, rgb = field.density(state, x, t), field.color(state, x, t, d)
    assert sigma.requires_grad and state.tables == {}

    with torch.no_grad():
        state = field.prepare()
        first = field.density(state, x, t), field.color(state, x, t, d)
        assert sorted(g for g, _ in state.tables) == ["app", "density"]
        kept = {k: v.table for k, v in state.tables.items()}
        again = field.density(state, x, t), field.color(state, x, t, d)
        assert all(state.tables[k].table is v for k, v in kept.items())  # reused, not rebuilt
    for a, b in zip(first, again):
        assert torch.equal(a, b)
    torch.testing.assert_close(first[0], sigma.detach(), rtol=0, atol=0)
    torch.testing.assert_close(first[1], rgb.detach(), rtol=1e-6, atol=1e-7)
