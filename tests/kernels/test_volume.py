"""Volume rendering: hand-computed golden weights, compositing, and stability at extreme densities."""

import math

import torch

from darenerf_plugin.kernels.volume import composite, render_weights


def test_golden_weights():
    # sigma * delta = [0, 0.5, 1.0, 2.0]: tau
    # T = exp(-[0, 0, 0.5, 1.5]) = [1, 1, 0.60653, 0.22313]
    # alpha = 1 - exp(-tau) = [0, 0.39347, 0.63212, 0.86466]
    # w = T * alpha = [0, 0.39347, 0.38340, 0.19293]
    sigma = torch.tensor([[0.0, 1.0, 2.0, 4.0]], dtype=torch.float64)
    deltas = torch.full((1, 4), 0.5, dtype=torch.float64)
    w, alpha = render_weights(sigma, deltas)
    expected = torch.tensor([[0.0, 1 - math.exp(-0.5), math.exp(-0.5) * (1 - math.exp(-1.0)),
                              math.exp(-1.5) * (1 - math.exp(-2.0))]], dtype=torch.float64)
    torch.testing.assert_close(w, expected, rtol=0, atol=1e-12)
    torch.testing.assert_close(alpha[0, 1], torch.tensor(1 - math.exp(-0.5), dtype=torch.float64))


def test_composite_background_fills_remaining_transmittance():
    w = torch.tensor([[0.25, 0.25]])
    rgb = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    z = torch.tensor([[1.0, 3.0]])
    color, acc, depth = composite(w, rgb, z, torch.ones(1, 3))
    torch.testing.assert_close(color, torch.tensor([[0.75, 0.75, 0.5]]))
    torch.testing.assert_close(acc, torch.tensor([0.5]))
    torch.testing.assert_close(depth, torch.tensor([1.0]))


def test_weights_sum_to_at_most_one_and_stay_finite_for_huge_density():
    sigma = torch.tensor([[0.0, 1e6, 1e6, 0.0, 5.0]], requires_grad=True)
    deltas = torch.full((1, 5), 0.01)
    w, _ = render_weights(sigma, deltas)
    assert torch.isfinite(w).all()
    assert float(w.detach().sum()) <= 1.0 + 1e-6
    torch.testing.assert_close(w[0, 1], torch.tensor(1.0))  # the first opaque sample takes everything
    w.sum().backward()
    assert torch.isfinite(sigma.grad).all()
