"""Ray geometry (kernels/rays.py, kernels/sampling.py) on the hard rays: misses, grazes, starts inside, empty
[near, far], zero direction components, NDC at the near plane and at infinity, very long and very short rays."""

from __future__ import annotations

import math

import pytest
import torch

from darenerf_plugin.kernels.rays import ndc_rays, pixel_rays, ray_box_intersect, undistort_points
from darenerf_plugin.kernels.sampling import samples_for_box, stratified_samples

DTYPES = pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
R2, R3 = math.sqrt(2.0), math.sqrt(3.0)
NEAR, FAR = 0.0, 10.0

# (t_min, t_max) per ray of each conftest.hard_ray_sets() entry, worked out by hand for the box [-1, 1]^3
HIT_INTERVALS = {
    "axis_aligned": [(2.0, 4.0)] * 6,  # from 3 units out along each axis, both signs
    "axis_aligned_negative_zero": [(2.0, 4.0)] * 6,
    "tangent_to_face": [(2.0, 4.0), (2.5, 2.0 / 0.6)],  # a closed box: a ray in a face plane is inside it
    "along_edge": [(2.0, 4.0)],
    "inside": [(0.0, 1.0), (0.0, 0.8), (0.0, 1.5 * R3), (0.0, 2.0)],  # starts inside: t_min = near
}
# rays that touch the box in a single point at this t: the interval is empty or one rounding error long
TOUCH_T = {"through_edge_point": [R2], "through_corner": [R3, R2]}


def box(dtype=torch.float32) -> torch.Tensor:
    return torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]], dtype=dtype)


def finite(*ts: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in ts)


@DTYPES
@pytest.mark.parametrize("name", list(HIT_INTERVALS))
def test_box_clipping_of_hitting_rays(hard_rays, name, dtype):
    """Axis-aligned, face-tangent, edge and inside rays clip to their hand-computed chords.

    Axis-aligned rays (zero components, +0 and -0), rays in a face plane, along an edge, and rays starting
    inside: the clipped interval equals the hand-computed chord.
    """
    o, d = (t.to(dtype) for t in hard_rays[name])
    t_min, t_max, hit = ray_box_intersect(o, d, box(dtype), NEAR, FAR)
    expected = torch.tensor(HIT_INTERVALS[name], dtype=dtype)
    assert hit.all() and finite(t_min, t_max)
    tol = 1e-6 if dtype == torch.float32 else 1e-14
    torch.testing.assert_close(torch.stack([t_min, t_max], -1), expected, rtol=0, atol=tol)


@DTYPES
@pytest.mark.parametrize("name", list(TOUCH_T))
def test_box_clipping_of_rays_grazing_an_edge_or_a_corner(hard_rays, name, dtype):
    """Rays touching the box only at an edge point or a corner get an empty, finite interval.

    Rays that touch the box in one point (an edge point, a corner): an empty or rounding-error-long interval
    at the touching point, finite, and no samples.
    """
    o, d = (t.to(dtype) for t in hard_rays[name])
    t_min, t_max, hit = ray_box_intersect(o, d, box(dtype), NEAR, FAR)
    eps = 4 * float(torch.finfo(dtype).eps)
    assert finite(t_min, t_max) and float((t_max - t_min).max()) <= eps
    torch.testing.assert_close(t_min, torch.tensor(TOUCH_T[name], dtype=dtype), rtol=0, atol=eps)
    _, deltas, valid = stratified_samples(t_min, t_max, 0.05, 8)
    assert float((deltas * valid).sum()) <= eps


@DTYPES
def test_box_clipping_of_missed_rays(hard_rays, dtype):
    """Rays that miss the box get no hit, t_min = t_max finite, and no samples.

    Rays pointing away, parallel to a slab outside it (a zero component), or passing beside the box: no hit,
    t_min = t_max finite, and stratified sampling gives no valid sample and zero deltas.
    """
    o, d = (t.to(dtype) for t in hard_rays["miss"])
    t_min, t_max, hit = ray_box_intersect(o, d, box(dtype), NEAR, FAR)
    assert not hit.any() and torch.equal(t_min, t_max) and finite(t_min, t_max)
    z, deltas, valid = stratified_samples(t_min, t_max, 0.05, 8)
    assert not valid.any() and float(deltas.abs().max()) == 0.0 and finite(z)


@DTYPES
@pytest.mark.parametrize("near,far", [(3.0, 3.0), (0.5, 0.5), (5.0, 1.0), (0.0, -1.0)],
                         ids=["near=far_in_box", "near=far_inside_start", "near>far", "far<0"])
def test_empty_near_far_range_clips_every_ray(hard_rays, near, far, dtype):
    """near = far or near > far: every ray (even one starting inside) gets an empty, finite interval."""
    o = torch.cat([hard_rays[k][0] for k in ("axis_aligned", "inside", "tangent_to_face")]).to(dtype)
    d = torch.cat([hard_rays[k][1] for k in ("axis_aligned", "inside", "tangent_to_face")]).to(dtype)
    t_min, t_max, hit = ray_box_intersect(o, d, box(dtype), near, far)
    assert not hit.any() and torch.equal(t_min, t_max) and finite(t_min, t_max)
    _, deltas, valid = stratified_samples(t_min, t_max, 0.05, 8)
    assert not valid.any() and float(deltas.abs().max()) == 0.0


@DTYPES
def test_ray_on_a_face_looking_out_misses(dtype):
    """Origin exactly on a face, pointing out of the box, with zero components elsewhere: an empty interval."""
    o = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 1.0, 1.0]], dtype=dtype)
    d = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, -0.0], [1 / R3, 1 / R3, 1 / R3]], dtype=dtype)
    t_min, t_max, hit = ray_box_intersect(o, d, box(dtype), NEAR, FAR)
    assert not hit.any() and torch.equal(t_min, t_max) and float(t_min.abs().max()) == 0.0


@DTYPES
def test_principal_point_pixel_gives_an_exactly_axis_aligned_ray(dtype):
    """The principal-point pixel ray is exactly (0, 0, -1) and clips to the exact chord.

    The pixel at the principal point (identity pose, zero distortion) looks exactly down -z, with exactly zero
    x and y components, and clips to the exact chord; zero distortion undistorts to the identity, bit for bit.
    """
    c2w = torch.eye(4, dtype=dtype)[:3].unsqueeze(0).repeat(1, 1, 1)
    c2w[0, 2, 3] = 3.0
    f = torch.tensor([50.0], dtype=dtype)
    c = torch.tensor([2.5], dtype=dtype)
    dist = torch.zeros(1, 4, dtype=dtype)
    o, d = pixel_rays(c2w, f, f, c, c, torch.tensor([2]), torch.tensor([2]), distortion=dist)
    assert d.abs().tolist()[0] == [0.0, 0.0, 1.0] and float(d[0, 2]) == -1.0
    t_min, t_max, hit = ray_box_intersect(o, d, box(dtype), NEAR, FAR)
    assert bool(hit) and (float(t_min), float(t_max)) == (2.0, 4.0)
    xd = torch.tensor([0.0, -0.7, 1e-30, 3.0], dtype=dtype)
    xu, yu = undistort_points(xd, -xd, torch.zeros(4, 4, dtype=dtype))
    assert torch.equal(xu, xd) and torch.equal(yu, -xd)


# -----------------------------------------------------------------------------------------------------------------
# NDC
# -----------------------------------------------------------------------------------------------------------------

W, H, F = 4.0, 3.0, 2.0  # 2f/W = 1, 2f/H = 4/3


@DTYPES
@pytest.mark.parametrize("near", [0.5, 1.0, 2.0])
def test_ndc_origins_on_the_near_plane(dtype, near):
    """NDC origins on the near plane: z_ndc = -1 exactly, t = 1 reaches z_ndc = +1.

    Origins already on the near plane (o_z = -near) stay where they are: z_ndc = -1 exactly, x/y the projection
    -(2f/W) o_x / o_z, -(2f/H) o_y / o_z; t = 1 is z_ndc = +1 (infinity).
    """
    o = torch.tensor([[0.0, 0.0, -near], [0.2, -0.1, -near], [-0.3, 0.25, -near]], dtype=dtype)
    d = torch.tensor([[0.0, 0.0, -1.0], [0.3, 0.2, -1.0], [-0.1, 0.0, -2.0]], dtype=dtype)
    on, dn = ndc_rays(o, d, W, H, F, near=near)
    assert on[:, 2].tolist() == [-1.0, -1.0, -1.0]
    expected_xy = torch.stack([-(2 * F / W) * o[:, 0] / o[:, 2], -(2 * F / H) * o[:, 1] / o[:, 2]], -1)
    torch.testing.assert_close(on[:, :2], expected_xy, rtol=0, atol=1e-7)
    torch.testing.assert_close((on + dn)[:, 2], torch.ones(3, dtype=dtype), rtol=0, atol=1e-7)
    # the on-axis ray's x, y direction components are exactly zero
    assert dn[0, :2].abs().tolist() == [0.0, 0.0]


@DTYPES
@pytest.mark.parametrize("depth", [1e3, 1e6, 1e12])
def test_ndc_points_towards_infinity_approach_z_ndc_one(dtype, depth):
    """World points at depth 1e3 .. 1e12 land on their NDC ray at z_ndc -> 1, t -> 1.

    A world point at depth 1e3 .. 1e12 lands on its NDC ray at z_ndc = 1 + 2 near / z -> 1 and t -> 1, with x, y
    on the projection of the direction; nothing overflows.
    """
    o = torch.tensor([[0.1, -0.2, 0.5]], dtype=dtype)
    d = torch.tensor([[0.2, 0.1, -1.0]], dtype=dtype)
    on, dn = ndc_rays(o, d, W, H, F, near=1.0)
    s = (depth + 0.5)  # p = o + s d has p_z = -depth
    p = o + s * d
    z_ndc = 1 + 2 / p[:, 2]
    t = (z_ndc - on[:, 2]) / dn[:, 2]
    assert finite(on, dn, t) and 0.0 < float(t) <= 1.0
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    assert abs(float(z_ndc) - 1.0) <= 2.0 / depth + tol and abs(float(t) - 1.0) <= 1.0 / depth + tol
    q = on + t[:, None] * dn
    proj = torch.stack([-(2 * F / W) * p[:, 0] / p[:, 2], -(2 * F / H) * p[:, 1] / p[:, 2]], -1)
    torch.testing.assert_close(q[:, :2], proj, rtol=0, atol=10 * tol)


@DTYPES
def test_ndc_direction_parallel_to_the_image_plane_stays_finite(dtype):
    """NDC warp of rays with d_z = 0 (+0, -0, tiny): finite outputs and gradients.

    d_z = 0 (+0, -0, or below the 1e-9 clamp), from the camera centre, from the near plane and from behind it:
    NDC origins and directions are finite, and so are their gradients.
    """
    o = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.2, -1.0], [0.3, -0.1, 0.7], [0.0, 0.0, 0.0], [0.5, 0.0, -1.0]],
                     dtype=dtype, requires_grad=True)
    d = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, -0.0], [0.6, -0.8, 0.0], [1.0, 0.0, 1e-12], [0.0, 0.0, 0.0]],
                     dtype=dtype, requires_grad=True)
    on, dn = ndc_rays(o, d, W, H, F, near=1.0)
    assert finite(on, dn)
    go, gd = torch.autograd.grad((on.sum() + dn.sum()) * 1e-20, [o, d])
    assert finite(go, gd)
    # a parallel ray starting on the near plane stays on it: z_ndc = -1, and it never moves in depth
    assert float(on[1, 2]) == -1.0


@DTYPES
def test_ndc_rays_at_the_near_plane_and_parallel_rays_clip_to_the_ndc_cube(dtype):
    """NDC rays span t in [0, 1] of the NDC cube; a ray with d_z = 0 is clipped away.

    NDC rays from the near plane span t in [0, 1] inside the NDC cube; a ray parallel to the image plane maps far
    outside it and is clipped away (no hit, finite interval).
    """
    o = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.1, 0.0], [0.0, 0.0, 0.0]], dtype=dtype)
    d = torch.tensor([[0.0, 0.0, -1.0], [0.2, -0.1, -1.0], [1.0, 0.0, 0.0]], dtype=dtype)
    on, dn = ndc_rays(o, d, W, H, F, near=1.0)
    t_min, t_max, hit = ray_box_intersect(on, dn, box(dtype), 0.0, 1.0)
    assert hit.tolist() == [True, True, False] and finite(t_min, t_max)
    assert t_min[:2].tolist() == [0.0, 0.0]
    torch.testing.assert_close(t_max[:2], torch.ones(2, dtype=dtype), rtol=0, atol=1e-6)


# -----------------------------------------------------------------------------------------------------------------
# Sample placement
# -----------------------------------------------------------------------------------------------------------------


@DTYPES
@pytest.mark.parametrize("u", [0.0, 0.5, 1.0 - 2**-24])
def test_stratified_samples_with_extreme_jitter_stay_in_the_interval(dtype, u):
    """Jitter at 0 and 1 - 2^-24: samples stay in [t_min, t_max) and deltas sum to its length.

    Jitter u = 0 and u -> 1 (its extremes): samples stay in [t_min, t_max), deltas in [0, step], and the valid
    deltas add up to the interval length.
    """
    t_min = torch.tensor([2.0, 0.0, 1e-6], dtype=dtype)
    t_max = torch.tensor([4.0, 1e-6, 1e-6 + 1e-3], dtype=dtype)
    step = 0.01
    z, deltas, valid = stratified_samples(t_min, t_max, step, 300, torch.full((3,), u, dtype=dtype))
    assert finite(z, deltas) and float(deltas.min()) >= 0.0 and float(deltas.max()) <= step * (1 + 1e-6)
    assert bool((z[valid] >= t_min.repeat_interleave(valid.sum(-1))).all())
    assert bool((z < t_max[:, None])[valid].all())
    torch.testing.assert_close(deltas.sum(-1), t_max - t_min, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("size", [1e-6, 1.0, 1e4])
@pytest.mark.parametrize("reso", [1, 2, 512])
def test_samples_for_box_at_extreme_box_and_grid_sizes(size, reso):
    """Boxes of 1e-6 .. 1e4 units with 1 .. 512 voxels: finite step, sample count covers the diagonal.

    A box of 1e-6 .. 1e4 units with 1 .. 512 voxels per axis: a positive finite step and 1 <= n <= max samples,
    with n * step covering the diagonal.
    """
    box_size = torch.full((3,), size)
    step, n = samples_for_box(box_size, torch.full((3,), reso), 0.5, 100_000)
    assert math.isfinite(step) and step > 0 and 1 <= n <= 100_000
    assert n == 100_000 or n * step >= size * math.sqrt(3) * (1 - 1e-6)


@pytest.mark.parametrize("k1,k2", [(-0.2, 0.05), (0.1, -0.05), (0.0, 0.0)], ids=["barrel", "pincushion", "none"])
def test_undistortion_at_the_image_corners_converges(k1, k2):
    """Photographic distortion at the corners of a wide image is inverted to 1e-6.

    Photographic distortion at the corners of a wide image (normalised radius up to 1.2, a 100 degree diagonal
    field of view) is inverted to 1e-6 (float32) / 1e-7 (float64), including points exactly on the axes (zero
    coordinates).
    """
    for dtype in (torch.float32, torch.float64):
        x = torch.tensor([0.0, 0.9, -0.9, 0.96, 0.0, -1.2, 1e-30], dtype=dtype)
        y = torch.tensor([0.0, 0.7, 0.675, -0.72, 1.0, 0.0, 0.0], dtype=dtype)
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        p1, p2 = 1e-3, -5e-4
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        dist = torch.tensor([[k1, k2, p1, p2]], dtype=dtype).expand(len(x), 4)
        xu, yu = undistort_points(xd, yd, dist)
        tol = 1e-6 if dtype == torch.float32 else 1e-7
        torch.testing.assert_close(xu, x, rtol=0, atol=tol)
        torch.testing.assert_close(yu, y, rtol=0, atol=tol)


def test_strong_barrel_distortion_is_inverted_where_the_fixed_point_iteration_oscillates():
    """A wide-angle lens (k1 = -0.35, k2 = 0.12): r (1 + k1 r^2 + k2 r^4) is monotonic, so every point has its one
    inverse, but at undistorted radii near 1.6 (the corners of a 1920 x 1080 image at fx = 800) OpenCV's
    fixed-point map is no contraction: its iterate was 0.45 off (360 px) after 20 iterations. Newton's method on the
    same equations reaches it."""
    k1, k2, p1, p2 = -0.35, 0.12, 1e-3, -5e-4
    for dtype in (torch.float32, torch.float64):
        x = torch.tensor([1.4, 1.3, -1.4, 1.5, 0.2], dtype=dtype)
        y = torch.tensor([0.79, 0.7, -0.79, 0.3, -0.1], dtype=dtype)
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        xu, yu = undistort_points(xd, yd, torch.tensor([[k1, k2, p1, p2]], dtype=dtype).expand(len(x), 4))
        tol = 1e-5 if dtype == torch.float32 else 1e-9
        torch.testing.assert_close(xu, x, rtol=0, atol=tol)
        torch.testing.assert_close(yu, y, rtol=0, atol=tol)


@pytest.mark.parametrize("k1,k2", [(-0.5, 0.1), (0.5, 0.2), (-1.0, 0.0)])
def test_undistortion_beyond_its_convergence_range_stays_finite(k1, k2):
    """Fisheye-strength distortion never yields inf / NaN undistorted points or ray directions.

    Fisheye-strength coefficients outside the documented convergence range (|k1| r^2 not small): the fixed-point
    iteration need not converge, but it must not produce inf or NaN; a point with no inverse (k1 = -1 maps no
    radius beyond 0.385 to its distorted radius 1) keeps its distorted coordinates, as OpenCV does.

    Regression: the iterate reached radial = 1 + k1 r^2 = 0 and divided by it: NaN ray directions.
    """
    x = torch.linspace(-1.5, 1.5, 31)
    dist = torch.tensor([[k1, k2, 1e-3, -1e-3]]).expand(31, 4)
    xu, yu = undistort_points(x, 0.75 * x, dist)
    assert finite(xu, yu)
    if k1 == -1.0:
        at_r1 = (x.abs() - 0.8).abs() < 1e-6  # distorted radius exactly 1: radial(first iterate) = 0
        assert int(at_r1.sum()) == 2
        assert torch.equal(xu[at_r1], x[at_r1]) and torch.equal(yu[at_r1], 0.75 * x[at_r1])
    # and whole pixel rays through such a camera (pixel centres at the same normalised points) are finite unit
    # vectors (before the fix, the two pixels at distorted radius 1 had NaN directions)
    c2w = torch.eye(4)[:3].unsqueeze(0).expand(31, 3, 4)
    f, c = torch.full((31,), 10.0), torch.full((31,), 0.5)
    o, d = pixel_rays(c2w, f, f, c, c, 10 * x, 7.5 * x, dist)  # (col + 0.5 - cx) / f = x, (row + 0.5 - cy) / f = 0.75 x
    assert finite(o, d)
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(31), rtol=0, atol=1e-6)
