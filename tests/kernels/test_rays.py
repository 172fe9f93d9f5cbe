"""Ray geometry: pixel-centre rays, box clipping golden cases, zero direction components, distortion inverse."""

import math

import torch

from darenerf_plugin.kernels.rays import pixel_rays, ray_box_intersect, undistort_points


def test_centre_pixel_looks_down_minus_z():
    c2w = torch.eye(4)[:3].unsqueeze(0)
    f = torch.tensor([10.0])
    # a 4x4 image: pixel (col 2, row 2) has centre (2.5, 2.5); with cx = cy = 2 -> direction (0.05, -0.05, -1)
    o, d = pixel_rays(c2w, f, f, torch.tensor([2.0]), torch.tensor([2.0]), torch.tensor([2]), torch.tensor([2]))
    expected = torch.tensor([[0.05, -0.05, -1.0]])
    expected = expected / expected.norm()
    torch.testing.assert_close(d, expected)
    torch.testing.assert_close(o, torch.zeros(1, 3))


def test_box_intersection_golden():
    box = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    o = torch.tensor([[0.0, 0.0, 5.0], [0.0, 0.0, 0.0], [3.0, 0.0, 5.0], [0.0, 0.0, 5.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    t_min, t_max, hit = ray_box_intersect(o, d, box, near=0.0, far=5.5)
    # ray 0 enters at z = 1 (t = 4), leaves at z = -1 (t = 6) clipped to far 5.5
    # ray 1 starts inside: [near, 1]; ray 2 misses (x = 3); ray 3 as ray 0
    torch.testing.assert_close(t_min[[0, 1, 3]], torch.tensor([4.0, 0.0, 4.0]))
    torch.testing.assert_close(t_max[[0, 1, 3]], torch.tensor([5.5, 1.0, 5.5]))
    assert hit.tolist() == [True, True, False, True]
    assert float(t_min[2]) == float(t_max[2])  # missed rays get an empty interval
    assert torch.isfinite(t_min).all() and torch.isfinite(t_max).all()


def test_undistort_inverts_distortion():
    k = torch.tensor([[0.1, -0.05, 0.001, -0.002]]).expand(50, 4)
    x = torch.linspace(-0.5, 0.5, 50)
    y = torch.linspace(0.4, -0.3, 50)
    r2 = x * x + y * y
    radial = 1 + 0.1 * r2 - 0.05 * r2 * r2
    xd = x * radial + 2 * 0.001 * x * y + (-0.002) * (r2 + 2 * x * x)
    yd = y * radial + 0.001 * (r2 + 2 * y * y) + 2 * (-0.002) * x * y
    xu, yu = undistort_points(xd, yd, k)
    torch.testing.assert_close(xu, x, atol=1e-6, rtol=0)
    torch.testing.assert_close(yu, y, atol=1e-6, rtol=0)
    assert math.isfinite(float(xu.sum()))
