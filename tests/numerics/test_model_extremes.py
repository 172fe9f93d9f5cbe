"""The whole RadianceModel forward (box clipping, stratified samples, occupancy skip, density, weights, colour where
weight > 1e-4, compositing) on the hard rays, at extreme densities and grid sizes, in float64 against float32, and
the occupancy grid when nothing or everything is occupied."""

from __future__ import annotations

import copy
import math

import pytest
import torch

from darenerf_plugin.kernels.rays import ndc_rays
from darenerf_plugin.models.occupancy import OccupancyGrid

# the HexPlane / TensoRF baseline planes, DaReNeRF's DTCWT planes, and DaReNeRF on a dynamic scene (time planes)
KINDS = {
    "dense-static": dict(planes="dense"),
    "dare-static": dict(planes="dare"),
    "dare-dynamic": dict(planes="dare", dynamic=True),
}
HITTING = ["axis_aligned", "axis_aligned_negative_zero", "tangent_to_face", "along_edge", "inside"]
EMPTY = ["miss", "through_edge_point", "through_corner"]


def forward(model, batch_of, o, d, dynamic, jitter=False):
    model.set_generator(torch.Generator().manual_seed(0))
    return model(batch_of(o, d, dynamic=dynamic), jitter=jitter)


def check_outputs(out, finite, tol=1e-6):
    rgb, acc, depth = (out[k].detach() for k in ("rgb", "accumulation", "depth"))
    assert finite([rgb, acc, depth])
    assert float(acc.min()) >= 0.0 and float(acc.max()) <= 1.0 + tol
    assert float(rgb.min()) >= -tol and float(rgb.max()) <= 1.0 + tol  # sigmoid colours on a white background


@pytest.mark.parametrize("name", HITTING + EMPTY)
@pytest.mark.parametrize("kind", list(KINDS))
def test_hard_rays_through_the_whole_model(make_model, batch_of, hard_rays, finite, grads_of, kind, name):
    """Axis-aligned, grazing, inside and missing rays through the whole model: finite, in range.

    Axis-aligned rays (exact zero components, +0 and -0), face-tangent, edge and inside rays get finite colour,
    accumulation in (0, 1] and finite parameter gradients; rays that miss or only touch an edge / a corner render
    exactly the background with no samples.
    """
    model = make_model(**KINDS[kind])
    dyn = KINDS[kind].get("dynamic", False)
    o, d = (t.float() for t in hard_rays[name])
    for jitter in (False, True):
        out = forward(model, batch_of, o, d, dyn, jitter)
        check_outputs(out, finite)
        if name in EMPTY:
            assert torch.equal(out["rgb"], torch.ones_like(out["rgb"]))
            assert float(out["accumulation"].abs().max()) == 0.0 and int(out["num_samples"]) == 0
        else:
            assert float(out["accumulation"].min()) > 0.01
    loss = out["rgb"].sum() + out["accumulation"].sum() + 1e-3 * out["depth"].sum()
    assert finite(grads_of(model, loss))


@pytest.mark.parametrize("kind", list(KINDS))
def test_zero_length_direction_renders_the_background(make_model, batch_of, finite, grads_of, kind):
    """A zero-length direction vector renders exactly the background, with finite gradients.

    Every component zero, from inside and from outside the box: all deltas are 0 (t spans no distance).
    """
    model = make_model(**KINDS[kind])
    o = torch.tensor([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    out = forward(model, batch_of, o, torch.zeros(2, 3), KINDS[kind].get("dynamic", False))
    check_outputs(out, finite)
    assert torch.equal(out["rgb"], torch.ones(2, 3)) and float(out["accumulation"].abs().max()) == 0.0
    assert finite(grads_of(model, out["rgb"].sum() + out["accumulation"].sum()))


@pytest.mark.parametrize("planes", ["dense", "dare"])
def test_ndc_scene_rays_from_the_near_plane_and_parallel_to_it(make_model, batch_of, finite, grads_of, planes):
    """NDC-scene rays from the near plane render finitely; a ray with d_z = 0 renders background.

    An NDC scene (box [-1, 1]^3, t in [0, 1]): forward-facing rays warped by ndc_rays start on the near plane
    (z_ndc = -1) and render finite colour with finite gradients; a ray parallel to the image plane (d_z = 0) maps
    far outside the cube and renders exactly the background.
    """
    model = make_model(planes=planes, ndc=True, near=0.0, far=1.0)
    o = torch.zeros(4, 3)
    d = torch.tensor([[0.0, 0.0, -1.0], [0.3, -0.2, -1.0], [-0.5, 0.4, -1.0], [1.0, 0.0, 0.0]])
    on, dn = ndc_rays(o, d, 4.0, 3.0, 2.0, near=1.0)
    assert on[:3, 2].tolist() == [-1.0, -1.0, -1.0]
    out = forward(model, batch_of, on, dn, False)
    check_outputs(out, finite)
    assert float(out["accumulation"][:3].min()) > 0.01
    assert out["rgb"][3].tolist() == [1.0, 1.0, 1.0] and float(out["accumulation"][3]) == 0.0
    assert finite(grads_of(model, out["rgb"].sum()))


@pytest.mark.parametrize("near,far", [(2.5, 2.5), (5.0, 1.0)], ids=["near=far", "near>far"])
def test_empty_near_far_range_renders_only_background(make_model, batch_of, hard_rays, finite, grads_of, near, far):
    """near = far or near > far: every ray renders exactly the background.

    A scene whose near bound equals or exceeds its far bound: every ray, including one starting inside the box,
    renders exactly the background; zero accumulation, finite gradients.
    """
    model = make_model(near=near, far=far)
    o = torch.cat([hard_rays[k][0] for k in HITTING]).float()
    d = torch.cat([hard_rays[k][1] for k in HITTING]).float()
    out = forward(model, batch_of, o, d, False)
    check_outputs(out, finite)
    assert torch.equal(out["rgb"], torch.ones_like(out["rgb"])) and float(out["accumulation"].abs().max()) == 0.0
    assert finite(grads_of(model, out["rgb"].sum() + out["accumulation"].sum()))


@pytest.mark.parametrize("kind", list(KINDS))
def test_density_of_a_million_makes_the_first_sample_opaque(make_model, batch_of, hard_rays, finite, grads_of, kind):
    """Density 1e6 in the model: the first sample takes all weight, accumulation exactly 1.

    softplus(raw + 1e6) ~ 1e6 everywhere: each hitting ray is opaque at its first sample (accumulation exactly 1,
    depth = that sample's t, colour = the field's colour there) and the gradients are finite.
    """
    model = make_model(density_shift=1e6, **KINDS[kind])
    dyn = KINDS[kind].get("dynamic", False)
    o, d = (t.float() for t in hard_rays["axis_aligned"])
    out = forward(model, batch_of, o, d, dyn)
    check_outputs(out, finite)
    assert out["accumulation"].tolist() == [1.0] * len(o)
    step, _ = model._step_and_samples()
    z0 = 2.0 + 0.5 * step  # these rays enter the box at t = 2
    torch.testing.assert_close(out["depth"], torch.full((len(o),), z0), rtol=0, atol=1e-6)
    with torch.no_grad():
        state = model.field.prepare()
        x0 = model._normalize(o + z0 * d)
        t0 = None if not dyn else torch.linspace(0, 1, len(o))[:, None] * 2 - 1
        expected = model.field.color(state, x0, t0, d)
    torch.testing.assert_close(out["rgb"], expected, rtol=0, atol=1e-6)
    assert finite(grads_of(model, out["rgb"].sum() + out["depth"].sum()))


@pytest.mark.parametrize("kind", list(KINDS))
def test_zero_density_renders_exactly_the_background(make_model, batch_of, hard_rays, finite, grads_of, kind):
    """Density exactly 0 in the model: no weight, colour exactly the background.

    softplus(raw - 1e4) = 0 exactly: no weight anywhere, colour exactly the background (a grey one here), no
    colour evaluated, finite (zero) gradients.
    """
    model = make_model(density_shift=-1e4, **KINDS[kind])
    o = torch.cat([hard_rays[k][0] for k in HITTING]).float()
    d = torch.cat([hard_rays[k][1] for k in HITTING]).float()
    batch = batch_of(o, d, dynamic=KINDS[kind].get("dynamic", False), background=0.25)
    out = model(batch, jitter=False)
    assert torch.equal(out["rgb"], batch.background) and float(out["accumulation"].abs().max()) == 0.0
    assert float(out["depth"].abs().max()) == 0.0 and int(out["num_samples"]) > 0
    grads = grads_of(model, out["rgb"].sum())
    assert finite(grads)


@pytest.mark.parametrize("init_voxels", [2**3, 512**3], ids=["2^3", "512^3"])
@pytest.mark.parametrize("planes", ["dense", "dare"])
def test_smallest_and_largest_grids(make_model, batch_of, hard_rays, finite, grads_of, planes, init_voxels):
    """2^3 and 512^3 grids (2x2 and 512x512 planes) render finite colour and gradients.

    The smallest grid (2 x 2 planes, 2 x 1 lines) and the largest configured one (512 x 512 planes, 1773
    samples per ray): finite colour and gradients on axis-aligned and inside rays, and the sample spacing covers
    the box.
    """
    model = make_model(planes=planes, init_voxels=init_voxels)
    assert model.reso.tolist() == [round(init_voxels ** (1 / 3))] * 3
    o = torch.cat([hard_rays[k][0] for k in ("axis_aligned", "inside")]).float()
    d = torch.cat([hard_rays[k][1] for k in ("axis_aligned", "inside")]).float()
    out = forward(model, batch_of, o, d, False)
    check_outputs(out, finite)
    step, n = model._step_and_samples()
    assert n * step >= 2 * math.sqrt(3) * (1 - 1e-6)
    assert finite(grads_of(model, out["rgb"].sum()))


def _probe_rays(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """n rays from a sphere of radius 3 aimed at random points of the box, in float64."""
    g = torch.Generator().manual_seed(seed)
    o = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1) * 3
    target = torch.rand(n, 3, generator=g, dtype=torch.float64) * 1.6 - 0.8
    return o, torch.nn.functional.normalize(target - o, dim=-1)


@pytest.mark.parametrize("kind", list(KINDS))
def test_float64_and_float32_render_the_same_colour(make_model, batch_of, hard_rays, kind):
    """A float64 copy of the model renders the float32 colour to 1e-5.

    A float64 copy of the model renders the float32 model's colour and accumulation to 1e-5 and its depth to
    1e-4 (t ~ 3), on random rays and on the hard ones; the parameter gradients agree to 1e-3 relative.
    """
    model = make_model(**KINDS[kind])
    dyn = KINDS[kind].get("dynamic", False)
    model64 = copy.deepcopy(model).double()
    o, d = _probe_rays(64, seed=1)
    o = torch.cat([o] + [hard_rays[k][0] for k in HITTING + EMPTY])
    d = torch.cat([d] + [hard_rays[k][1] for k in HITTING + EMPTY])
    out32 = model(batch_of(o.float(), d.float(), dynamic=dyn), jitter=False)
    out64 = model64(batch_of(o, d, dynamic=dyn), jitter=False)
    assert out64["rgb"].dtype == torch.float64
    torch.testing.assert_close(out32["rgb"].double(), out64["rgb"], rtol=0, atol=1e-5)
    torch.testing.assert_close(out32["accumulation"].double(), out64["accumulation"], rtol=0, atol=1e-5)
    torch.testing.assert_close(out32["depth"].double(), out64["depth"], rtol=0, atol=1e-4)
    target = torch.full((len(o), 3), 0.3, dtype=torch.float64)
    g32 = torch.autograd.grad(((out32["rgb"] - target.float()) ** 2).sum(), list(model.parameters()))
    g64 = torch.autograd.grad(((out64["rgb"] - target) ** 2).sum(), list(model64.parameters()))
    for a, b in zip(g32, g64):
        torch.testing.assert_close(a.double(), b, rtol=0, atol=1e-3 * max(1.0, float(b.abs().max())))


def test_thin_medium_in_front_of_a_dense_wall_float32_matches_float64(make_wall_model, batch_of, wall_rays,
                                                                       finite, grads_of):
    """A thin medium in front of a 1e6-density wall: float32 matches float64, accumulation <= 1.

    sigma = 0.1 for x < 0, then 1e6 (tau ~ 3.6e6 per sample): float32 renders the float64 colour to 1e-5, with
    accumulation <= 1 and finite gradients.

    Regression: the float32 exclusive sum cumsum(tau) - tau lost the thin medium's optical depth in front of the
    wall (its ulp there is 0.25), giving accumulation 1.0021 and a colour error of 1.1e-3.
    """
    model = make_wall_model(0.05, 5e5)
    o, d = wall_rays
    out = model(batch_of(o, d), jitter=False)
    out64 = copy.deepcopy(model).double()(batch_of(o.double(), d.double()), jitter=False)
    check_outputs(out, finite)
    torch.testing.assert_close(out["accumulation"].double(), out64["accumulation"], rtol=0, atol=1e-6)
    torch.testing.assert_close(out["rgb"].double(), out64["rgb"], rtol=0, atol=1e-5)
    assert finite(grads_of(model, out["rgb"].sum()))


# -----------------------------------------------------------------------------------------------------------------
# Occupancy grid
# -----------------------------------------------------------------------------------------------------------------


def _blob(x: torch.Tensor, t) -> torch.Tensor:
    """Density 100 inside a ball of radius 0.3 around (0.5, 0, 0), 0 elsewhere."""
    return 100.0 * ((x - torch.tensor([0.5, 0.0, 0.0])).norm(dim=-1) < 0.3).float()


def test_occupancy_update_with_nothing_occupied_is_refused():
    """An occupancy update that would leave nothing occupied is refused; the previous grid stays.

    A density that is zero everywhere would empty the grid: the update is refused (returns False) both before
    any grid exists (the grid stays inactive and lets everything through) and after one (the previous grid and
    the update count are kept).
    """
    occ = OccupancyGrid()
    zero = lambda x, t: torch.zeros(x.shape[0])  # noqa: E731
    assert occ.update(zero, (8, 8, 8), 0.1, 25.0, 1e-4, None) is False
    assert not occ.active and bool(occ.query(torch.tensor([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])).all())
    assert occ.update(_blob, (8, 8, 8), 0.1, 25.0, 1e-4, None) is True
    before = occ.grid.clone()
    assert 0 < int(before.sum()) < before.numel()
    assert occ.update(zero, (8, 8, 8), 0.1, 25.0, 1e-4, torch.linspace(-1, 1, 3)) is False
    assert torch.equal(occ.grid, before) and int(occ.updates) == 1
    # a density of exactly zero with a threshold of 0: alpha 0 is not above it, still refused
    assert occ.update(zero, (4, 4, 4), 0.1, 25.0, 0.0, None) is False and torch.equal(occ.grid, before)


@pytest.mark.parametrize("sigma", [1e6, float("inf")], ids=["1e6", "inf"])
def test_occupancy_update_with_everything_occupied(sigma):
    """A density of 1e6 / inf everywhere occupies the whole grid, boundary points included.

    A density of 1e6 (or an overflowed inf) everywhere occupies every voxel: the grid is all True, points on the
    box boundary (exactly +-1) are occupied, points outside are not, and the bounds are the whole box.
    """
    occ = OccupancyGrid()
    assert occ.update(lambda x, t: torch.full((x.shape[0],), sigma), (5, 6, 7), 0.1, 25.0, 1e-4, None) is True
    assert bool(occ.grid.all()) and tuple(occ.grid.shape) == (5, 6, 7)
    pts = torch.tensor([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], [0.0, 1.0, -1.0], [1.0 + 1e-6, 0.0, 0.0],
                        [0.0, -1e30, 0.0]])
    assert occ.query(pts).tolist() == [True, True, True, False, False]
    assert occ.occupied_bounds().tolist() == [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]


def test_model_occupancy_update_with_zero_density_keeps_box_and_rendering(make_model, batch_of, hard_rays):
    """The model's occupancy update on an empty scene is skipped: box and rendering unchanged.

    RadianceModel.update_occupancy on an empty scene (density 0 everywhere) is skipped with a message: the scene
    box, the (inactive) grid and the rendering are unchanged, and no NaN appears from shrinking to nothing.
    """
    model = make_model(density_shift=-1e4)
    o = torch.cat([hard_rays[k][0] for k in HITTING]).float()
    d = torch.cat([hard_rays[k][1] for k in HITTING]).float()
    before = model(batch_of(o, d), jitter=False)["rgb"].detach()
    box = model.aabb.clone()
    events = model.update_occupancy(shrink=True, step=0)
    assert any("skipped" in e for e in events)
    assert torch.equal(model.aabb, box) and not model.occupancy.active
    assert torch.equal(model(batch_of(o, d), jitter=False)["rgb"], before)


@pytest.mark.parametrize("kind", list(KINDS))
def test_hard_rays_with_a_partially_occupied_grid(make_model, batch_of, hard_rays, finite, grads_of, kind):
    """The hard rays through a model whose occupancy grid keeps only a ball stay finite.

    With an occupancy grid that keeps only a ball, every hard ray still renders finite values in range with
    finite gradients; the grid drops samples (fewer than without it), and rays that miss stay exactly background.
    """
    model = make_model(**KINDS[kind])
    dyn = KINDS[kind].get("dynamic", False)
    o = torch.cat([t[0] for t in hard_rays.values()]).float()
    d = torch.cat([t[1] for t in hard_rays.values()]).float()
    before = forward(model, batch_of, o, d, dyn)
    times = torch.linspace(-1, 1, 3) if dyn else None
    assert model.occupancy.update(lambda x, t: _blob(x, t), (8, 8, 8), 0.1, 25.0, 1e-4, times)
    out = forward(model, batch_of, o, d, dyn)
    check_outputs(out, finite)
    assert 0 < int(out["num_samples"]) < int(before["num_samples"])
    missed = before["accumulation"].detach() == 0
    assert bool(missed.any()) and torch.equal(out["rgb"][missed], torch.ones_like(out["rgb"][missed]))
    assert finite(grads_of(model, out["rgb"].sum() + out["accumulation"].sum()))


@pytest.mark.parametrize("shrink", [False, True])
def test_model_occupancy_update_with_everything_occupied_changes_nothing(make_model, batch_of, hard_rays, finite,
                                                                         shrink):
    """An all-occupied occupancy update keeps every sample and the rendering (to 1e-5).

    Everything occupied (density ~1e2 everywhere): the update succeeds, the box does not shrink, every sample
    inside the box is kept, and the rendering equals the one before (to 1e-5 after the crop-resample).
    """
    model = make_model(density_shift=100.0, distance_scale=0.001)
    o, d = _probe_rays(32, seed=2)
    o = torch.cat([o, hard_rays["axis_aligned"][0], hard_rays["inside"][0]]).float()
    d = torch.cat([d, hard_rays["axis_aligned"][1], hard_rays["inside"][1]]).float()
    before = model(batch_of(o, d), jitter=False)
    box = model.aabb.clone()
    model.update_occupancy(shrink=shrink, step=0)
    assert model.occupancy.active and bool(model.occupancy.grid.all())
    torch.testing.assert_close(model.aabb, box, rtol=0, atol=1e-6)
    after = model(batch_of(o, d), jitter=False)
    check_outputs(after, finite)
    assert int(after["num_samples"]) == int(before["num_samples"])
    torch.testing.assert_close(after["rgb"], before["rgb"], rtol=0, atol=1e-5)
