"""The NDC warp (NeRF appendix C): golden values worked by hand, and the properties the sampler relies on."""

from __future__ import annotations

import torch

from darenerf_plugin.kernels.rays import ndc_rays

# a 4 x 3 image with focal 2: 2f/W = 1, 2f/H = 4/3
W, H, F = 4.0, 3.0, 2.0


def ndc_point(p: torch.Tensor, near: float = 1.0) -> torch.Tensor:
    """NDC of world points (camera-aligned, looking down -z): the projection the warp is built from."""
    return torch.stack([-(2 * F / W) * p[:, 0] / p[:, 2], -(2 * F / H) * p[:, 1] / p[:, 2], 1 + 2 * near / p[:, 2]], -1)


def test_hand_computed_ray():
    # o = (0.1, -0.2, 0.5), d = (0.2, 0.1, -1), near 1:
    #   t0 = -(1 + 0.5) / -1 = 1.5, o' = o + 1.5 d = (0.4, -0.05, -1)
    #   o_ndc = (-1 * 0.4 / -1, -(4/3) * -0.05 / -1, 1 + 2 / -1) = (0.4, -0.0667, -1)
    #   d_ndc = (-1 * (-0.2 - -0.4), -(4/3) * (-0.1 - 0.05), -2 / -1) = (-0.2, 0.2, 2)
    o = torch.tensor([[0.1, -0.2, 0.5]], dtype=torch.float64)
    d = torch.tensor([[0.2, 0.1, -1.0]], dtype=torch.float64)
    on, dn = ndc_rays(o, d, W, H, F, near=1.0)
    torch.testing.assert_close(on, torch.tensor([[0.4, -0.2 / 3, -1.0]], dtype=torch.float64))
    torch.testing.assert_close(dn, torch.tensor([[-0.2, 0.2, 2.0]], dtype=torch.float64))
    # the world point o + 3 d = (0.7, 0.1, -2.5) projects to (0.28, 0.0533, 0.2), which is t = 0.6 on the NDC ray
    p = o + 3 * d
    torch.testing.assert_close(ndc_point(p), torch.tensor([[0.28, 0.16 / 3, 0.2]], dtype=torch.float64))
    torch.testing.assert_close(on + 0.6 * dn, ndc_point(p))


def test_near_plane_maps_to_minus_one_and_infinity_to_plus_one():
    near = 1.0
    o = torch.zeros(3, 3, dtype=torch.float64)
    d = torch.tensor([[0.0, 0.0, -1.0], [0.3, -0.2, -1.0], [-0.5, 0.4, -2.0]], dtype=torch.float64)
    on, dn = ndc_rays(o, d, W, H, F, near=near)
    # t = 0: the ray's point at depth -n has z_ndc = -1
    torch.testing.assert_close(on[:, 2], torch.full((3,), -1.0, dtype=torch.float64))
    # t = 1: depth -> -inf has z_ndc = +1, and x, y are the projection of the direction
    end = on + dn
    torch.testing.assert_close(end[:, 2], torch.ones(3, dtype=torch.float64))
    torch.testing.assert_close(end[:, 0], -(2 * F / W) * d[:, 0] / d[:, 2])
    torch.testing.assert_close(end[:, 1], -(2 * F / H) * d[:, 1] / d[:, 2])
    # an on-axis point at depth 2 (z = -2) is z_ndc = 1 + 2n/z = 0, half way along t
    torch.testing.assert_close(on[0] + 0.5 * dn[0], torch.tensor([0.0, 0.0, 0.0], dtype=torch.float64))


def test_other_near_plane():
    # with near = 2 the ray starts at depth 2: z_ndc(-2) = 1 + 4 / -2 = -1, and depth 4 is z_ndc = 0
    o = torch.zeros(1, 3, dtype=torch.float64)
    d = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    on, dn = ndc_rays(o, d, W, H, F, near=2.0)
    torch.testing.assert_close(on, torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64))
    torch.testing.assert_close(ndc_point(torch.tensor([[0.0, 0.0, -4.0]], dtype=torch.float64), near=2.0)[:, 2],
                               (on + 0.5 * dn)[:, 2])


def test_every_point_of_a_ray_lands_on_its_ndc_ray():
    g = torch.Generator().manual_seed(0)
    o = torch.rand(64, 3, generator=g, dtype=torch.float64) - 0.5
    d = torch.rand(64, 3, generator=g, dtype=torch.float64) - 0.5
    d[:, 2] = -0.5 - torch.rand(64, generator=g, dtype=torch.float64)
    on, dn = ndc_rays(o, d, W, H, F)
    for s in (4.0, 10.0, 60.0):  # beyond the near plane: p_z <= 0.5 - 0.5 s < -1
        p = o + s * d
        q = ndc_point(p)
        t = (q[:, 2] - on[:, 2]) / dn[:, 2]
        assert ((t > 0) & (t < 1)).all()
        torch.testing.assert_close(on + t[:, None] * dn, q)


def test_direction_scale_does_not_change_the_warp():
    o = torch.tensor([[0.1, 0.2, 0.0]], dtype=torch.float64)
    d = torch.tensor([[0.1, -0.3, -1.0]], dtype=torch.float64)
    a = ndc_rays(o, d, W, H, F)
    b = ndc_rays(o, 7.0 * d, W, H, F)
    torch.testing.assert_close(a[0], b[0])
    torch.testing.assert_close(a[1], b[1])


def test_parallel_rays_stay_finite():
    on, dn = ndc_rays(torch.zeros(1, 3), torch.tensor([[1.0, 0.0, 0.0]]), W, H, F)
    assert torch.isfinite(on).all() and torch.isfinite(dn).all()
