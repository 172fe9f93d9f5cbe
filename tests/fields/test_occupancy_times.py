"""The occupancy grid of a dynamic scene maximises the density over time: over every node of the time grid
(num_times 0, exact for planes interpolated linearly in t) it keeps content that exists only between a fixed set
of evenly spaced times, which that set culls."""

from __future__ import annotations

import pytest
import torch

from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.models.base import ModelContext
from darenerf_plugin.models.radiance import GridScheduleConfig, OccupancyConfig, RadianceModelConfig

T = 15  # time nodes at -1 + 2 i / 14; 8 evenly spaced times hit exactly the even nodes


def model_with_a_blip(num_times: int, blip_node: int = 5):
    """Density 1 at x < -0.8 at all times (static content) plus density 1 everywhere at time node ``blip_node`` only
    (content that moves through: present at one node, linearly fading to 0 at the neighbouring nodes)."""
    cfg = RadianceModelConfig(
        field=PlaneFieldConfig(density_basis="sum", density_activation="relu",
                               density_components=(1, 1, 1), app_components=(1, 1, 1)),
        grid=GridScheduleConfig(init_voxels=16**3, final_voxels=16**3, upsample_steps=(), time_init=T, time_final=T),
        occupancy=OccupancyConfig(update_steps=(1,), num_times=num_times, shrink_box=False))
    ctx = ModelContext(scene_box=((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), near=0.0, far=10.0, ndc=False,
                       dynamic=True, num_times=30, max_steps=10)
    model = cfg.setup(context=ctx)
    field = model.field
    state = field.prepare()
    planes = [torch.zeros_like(p) for p in state.planes["density"] + state.planes["app"]]
    partners = [torch.zeros_like(q) for q in state.partners["density"] + state.partners["app"]]
    assert partners[0].shape[-1] == T  # (1, R, Z, T): time is the partner plane's width
    planes[0] = torch.ones_like(planes[0])  # XY
    partners[0][..., blip_node] = 1.0  # ZT: the blip
    planes[1][..., :2] = 1.0  # XZ at the two lowest x texels (width indexes x) ...
    partners[1] = torch.ones_like(partners[1])  # ... times YT = 1 at all times: static
    field.planes.set_planes(planes + partners)
    return model


@pytest.mark.parametrize("num_times, blip_kept", [(0, True), (8, False)])
def test_occupancy_keeps_content_between_sampled_times_only_on_time_nodes(num_times, blip_kept):
    model = model_with_a_blip(num_times)
    events = model.update_occupancy(shrink=False, step=1)
    assert "occupied" in events[0]
    grid = model.occupancy
    centre = grid.query(torch.tensor([[0.2, 0.1, -0.3]]))
    static = grid.query(torch.tensor([[-1.0, 0.1, -0.3]]))
    assert bool(static[0])
    assert bool(centre[0]) is blip_kept
    if num_times == 0:
        torch.testing.assert_close(model.occupancy_times(), torch.linspace(-1, 1, T))


def test_time_nodes_follow_the_time_grid_through_upsampling():
    model = model_with_a_blip(0)
    model.field.resample(tuple(model.reso.tolist()), 21)
    assert model.field.time_knots() == int(model.field.time_reso) >= 21
    assert len(model.occupancy_times()) == model.field.time_knots()


def test_negative_time_count_is_refused_naming_the_flag():
    from darenerf_plugin.configs.checks import config_problems

    problems = list(config_problems(RadianceModelConfig(occupancy=OccupancyConfig(num_times=-1)), ("model",)))
    assert problems == ["--model.occupancy.num-times must be >= 0 (0 = every node of the time grid), got -1"]
    assert not list(config_problems(RadianceModelConfig(occupancy=OccupancyConfig(num_times=0)), ("model",)))
