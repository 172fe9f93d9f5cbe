"""mip-NeRF 360's distortion loss: the O(S) running-sum form against the double sum it stands for, a hand-computed
case, and its wiring into the model's losses (off by default)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from darenerf_plugin.configs.checks import config_problems
from darenerf_plugin.kernels.volume import distortion_loss


def _double_sum(w, z, deltas, t_min, t_max):
    span = (t_max - t_min)[:, None]
    s, ds = (z - t_min[:, None]) / span, deltas / span
    pair = (w[:, :, None] * w[:, None, :] * (s[:, :, None] - s[:, None, :]).abs()).sum((1, 2))
    return pair + (w ** 2 * ds).sum(-1) / 3


def test_running_sums_equal_the_double_sum():
    g = torch.Generator().manual_seed(0)
    t_min, t_max = torch.rand(7, generator=g, dtype=torch.float64), 2 + torch.rand(7, generator=g, dtype=torch.float64)
    z = torch.sort(t_min[:, None] + (t_max - t_min)[:, None] * torch.rand(7, 40, generator=g, dtype=torch.float64))[0]
    deltas = torch.rand(7, 40, generator=g, dtype=torch.float64) * 0.05
    w = torch.rand(7, 40, generator=g, dtype=torch.float64) / 40
    torch.testing.assert_close(distortion_loss(w, z, deltas, t_min, t_max), _double_sum(w, z, deltas, t_min, t_max))


def test_golden_split_and_compact_rays():
    # a ray with half its weight at s = 0.25 and half at 0.75 (zero-width intervals): 2 * 0.5 * 0.5 * 0.5 = 0.25;
    # all of it in one interval of width 0.1 of the ray: 1/3 * 1 * 0.1
    t_min, t_max = torch.tensor([1.0, 1.0]), torch.tensor([3.0, 3.0])
    z = torch.tensor([[1.5, 2.5], [2.0, 2.9]])
    deltas = torch.tensor([[0.0, 0.0], [0.2, 0.0]])
    w = torch.tensor([[0.5, 0.5], [1.0, 0.0]])
    torch.testing.assert_close(distortion_loss(w, z, deltas, t_min, t_max), torch.tensor([0.25, 0.1 / 3]))


def test_model_adds_it_only_when_weighted_and_training(make_model, batch_of):
    o = torch.tensor([[-3.0, 0.1, 0.2], [-3.0, -0.3, 0.5]])
    rays = batch_of(o, torch.tensor([[1.0, 0.0, 0.0]] * 2))
    labelled = dataclasses.replace(rays, rgb=torch.zeros(2, 3))
    model = make_model()
    assert "distortion" not in model.losses(model(rays), labelled, 1.0)
    model.config = dataclasses.replace(model.config, distortion_weight=0.5)
    out = model(rays)
    loss = model.losses(out, labelled, 1.0)["distortion"]
    assert loss.reduction == "ray_mean"
    assert float(out["_distortion"].min()) > 0  # the initial field has density along both rays
    assert float(loss.value) == pytest.approx(0.5 * float(out["_distortion"].mean()))
    with torch.no_grad():
        assert "_distortion" not in model(rays, jitter=False)  # evaluation renders skip it
    cfg = dataclasses.replace(model.config, distortion_weight=-1.0)
    assert any("distortion-weight" in p for p in config_problems(cfg))
