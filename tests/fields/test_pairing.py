"""The plane pairing and the renderer's distance scale, pinned by fields whose signal lives on one pair only.

HexPlane pairs XY.ZT, XZ.YT, YZ.XT; TensoRF VM pairs XY.Z, XZ.Y, YZ.X (upstream matMode / vecMode). Planes are filled
with affine functions of their normalised coordinates, which bilinear interpolation with align_corners=True
reproduces exactly, so the density of a one-pair field is a known product at every point. A wrong pairing, a
swapped width / height axis, or time on the wrong axis of a spatio-temporal plane changes the product.
"""

from __future__ import annotations

import math

import pytest
import torch

from darenerf_plugin.fields.base import FieldContext
from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.models.base import ModelContext
from darenerf_plugin.models.radiance import GridScheduleConfig, OccupancyConfig, RadianceModelConfig
from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig

AXES = {"XY": (0, 1), "XZ": (0, 2), "YZ": (1, 2)}
# the pair k of each spatial plane and its partner axis (HexPlane matMode / vecMode)
PAIRS = [("XY", 2), ("XZ", 1), ("YZ", 0)]
RESO = (10, 12, 14)  # distinct per axis, so a plane built for the wrong axes has the wrong shape or values
TIME_RESO = 8


def _affine(h: int, w: int, c0: float, cw: float, ch: float, channels: int) -> torch.Tensor:
    """(1, channels, h, w): channel 0 = c0 + cw * u_w + ch * u_h over [-1, 1]^2, the other channels 0."""
    uh = torch.linspace(-1, 1, h)[:, None]
    uw = (torch.linspace(-1, 1, w) if w > 1 else torch.zeros(1))[None, :]  # a line is sampled at width 0
    out = torch.zeros(1, channels, h, w)
    out[0, 0] = c0 + cw * uw + ch * uh
    return out


def _one_pair_field(planes_cfg, dynamic: bool, k: int):
    cfg = PlaneFieldConfig(planes=planes_cfg, density_basis="sum", density_activation="relu",
                           density_components=(2, 2, 2), app_components=(2, 2, 2))
    field = cfg.setup(context=FieldContext(dynamic=dynamic, num_times=8, grid_reso=RESO, time_reso=TIME_RESO))
    st = field.prepare()
    new_planes, new_partners = [], []
    for g in ("density", "app"):
        for j in range(3):
            p, q = st.planes[g][j], st.partners[g][j]
            c = p.shape[1]
            if g == "density" and j == k:
                new_planes.append(_affine(p.shape[2], p.shape[3], 1.0, 0.5, 0.25, c))
                # partner: height = its spatial axis, width = time (a TensoRF line has width 1)
                new_partners.append(_affine(q.shape[2], q.shape[3], 2.0, -0.7, 0.3, c))
            else:
                new_planes.append(torch.zeros_like(p))
                new_partners.append(torch.zeros_like(q))
    if dynamic:
        field.planes.set_planes(new_planes + new_partners)
    else:
        field.planes.set_planes(new_planes)
        field.lines.set_planes(new_partners)
    return field


@pytest.mark.parametrize("planes_cfg", [DensePlaneConfig(), DarePlaneConfig()], ids=["dense", "dare"])
@pytest.mark.parametrize("dynamic", [True, False], ids=["hexplane", "tensorf"])
@pytest.mark.parametrize("k", [0, 1, 2])
def test_signal_on_one_pair_is_the_product_of_its_plane_and_partner(planes_cfg, dynamic, k):
    name, v = PAIRS[k]
    a, b = AXES[name]
    field = _one_pair_field(planes_cfg, dynamic, k)
    # the spatial plane spans (width = axis a, height = axis b); the partner (height = axis v, width = time)
    p = field.prepare().planes["density"][k]
    assert tuple(p.shape[-2:]) == (RESO[b], RESO[a])
    q = field.prepare().partners["density"][k]
    assert tuple(q.shape[-2:]) == (RESO[v], TIME_RESO if dynamic else 1)

    g = torch.Generator().manual_seed(k)
    x = torch.rand(500, 3, generator=g) * 2 - 1
    t = torch.rand(500, 1, generator=g) * 2 - 1
    with torch.no_grad():
        sigma = field.density(field.prepare(), x, t if dynamic else None)
    plane = 1.0 + 0.5 * x[:, a] + 0.25 * x[:, b]
    # a TensoRF line is sampled at width coordinate 0: the time term vanishes
    partner = 2.0 + 0.3 * x[:, v] - (0.7 * t[:, 0] if dynamic else 0.0)
    torch.testing.assert_close(sigma, plane * partner, atol=1e-4, rtol=1e-4)


def test_a_swapped_pairing_is_detected():
    """The expected product of another pair does not match: the test above can fail."""
    field = _one_pair_field(DensePlaneConfig(), True, 0)
    x = torch.rand(200, 3) * 2 - 1
    t = torch.rand(200, 1) * 2 - 1
    with torch.no_grad():
        sigma = field.density(field.prepare(), x, t)
    wrong = (1.0 + 0.5 * x[:, 0] + 0.25 * x[:, 1]) * (2.0 + 0.3 * x[:, 1] - 0.7 * t[:, 0])  # XY.YT
    assert (sigma - wrong).abs().max() > 0.05


@pytest.mark.parametrize("sigma0", [0.01, 0.04])
def test_opacity_along_a_ray_uses_the_distance_scale(sigma0):
    """A constant density sigma0 over a ray of length L inside the box gives accumulation 1 - exp(-sigma0 L 25)
    (TensoRF / HexPlane distance_scale 25); dropping the scale would give 1 - exp(-sigma0 L)."""
    cfg = RadianceModelConfig(
        field=PlaneFieldConfig(density_basis="sum", density_activation="relu",
                               density_components=(1, 1, 1), app_components=(1, 1, 1)),
        grid=GridScheduleConfig(init_voxels=16**3, final_voxels=16**3, upsample_steps=()),
        occupancy=OccupancyConfig(update_steps=()))
    ctx = ModelContext(scene_box=((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), near=0.0, far=10.0, ndc=False,
                       dynamic=False, num_times=1, max_steps=10)
    model = cfg.setup(context=ctx)
    field = model.field
    planes = [torch.zeros_like(p) for p in field.prepare().planes["density"] + field.prepare().planes["app"]]
    planes[0] = torch.ones_like(planes[0])
    lines = [torch.zeros_like(q) for q in field.prepare().partners["density"] + field.prepare().partners["app"]]
    lines[0] = torch.full_like(lines[0], sigma0)
    field.planes.set_planes(planes)
    field.lines.set_planes(lines)
    # rays along +x through the box from outside: the path inside is 2 world units; one ray at twice the
    # direction length checks that the optical depth uses the ray's metric length, not its parameter
    o = torch.tensor([[-3.0, 0.1, -0.2], [-3.0, -0.3, 0.4]])
    d = torch.tensor([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    out = model.render(RayBatch(origins=o, dirs=d), chunk=16)
    expected = 1 - math.exp(-sigma0 * 2.0 * 25.0)
    torch.testing.assert_close(out["accumulation"], torch.full((2,), expected), atol=2e-3, rtol=0)
    assert abs(expected - (1 - math.exp(-sigma0 * 2.0))) > 0.3  # the unscaled value is far off
