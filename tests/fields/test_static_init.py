"""``static_init``: a dynamic field that starts equal at every time (K-Planes' time planes of ones), with the fused
features at the random init's spread; off, every time slice starts from its own random field."""

from __future__ import annotations

import pytest
import torch

from darenerf_plugin.fields.base import FieldContext
from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig

RESO = (16, 16, 16)
SCALE = 0.1


def _field(planes_cfg, static: bool, dynamic: bool = True):
    torch.manual_seed(0)
    cfg = PlaneFieldConfig(planes=planes_cfg, density_components=(8, 8, 8), app_components=(8, 8, 8), app_dim=4,
                           density_activation="relu", init_scale=SCALE, static_init=static)
    return cfg.setup(context=FieldContext(dynamic=dynamic, num_times=8, grid_reso=RESO, time_reso=8))


def _density_at_times(field, times):
    torch.manual_seed(1)
    x = torch.rand(256, 3) * 1.6 - 0.8
    st = field.prepare()
    with torch.no_grad():
        return [field.density(st, x, torch.full((256, 1), t)) for t in times]


@pytest.mark.parametrize("planes_cfg", [DensePlaneConfig(), DarePlaneConfig()], ids=["dense", "dare-planes"])
def test_static_init_is_the_same_field_at_every_time(planes_cfg):
    times = (-1.0, -0.3, 0.45, 1.0)
    first, *rest = _density_at_times(_field(planes_cfg, static=True), times)
    assert float(first.std()) > 0  # a field, not zero
    for d in rest:
        torch.testing.assert_close(d, first, rtol=0, atol=1e-5)
    first, *rest = _density_at_times(_field(planes_cfg, static=False), times)
    assert all(float((d - first).abs().max()) > 1e-3 for d in rest)  # the random init differs between times


@pytest.mark.parametrize("planes_cfg", [DensePlaneConfig(), DarePlaneConfig()], ids=["dense", "dare-planes"])
def test_fused_features_keep_the_random_inits_spread(planes_cfg):
    feats = {}
    for static in (True, False):
        field = _field(planes_cfg, static)
        st = field.prepare()
        torch.manual_seed(2)
        x, t = torch.rand(4096, 3) * 1.6 - 0.8, torch.rand(4096, 1) * 2 - 1
        with torch.no_grad():
            feats[static] = torch.cat(field._fused(st, "density", x, t), dim=-1)
        if static:  # the time planes are exactly 1 (their decoded values for DaRe planes)
            for q in st.partners["density"] + st.partners["app"]:
                torch.testing.assert_close(q, torch.ones_like(q), rtol=0, atol=1e-5)
    # at the texels P Q has the same spread both ways (SCALE^2 N(0, 1) * 1 against SCALE N(0, 1) * SCALE N(0, 1));
    # bilinear sampling at random points scales the variance of i.i.d. texels by E[sum w_i^2] = (2/3)^2 per plane,
    # which the time planes of ones escape: the std ratio is 1 / (2/3) = 1.5
    ratio = float(feats[True].std() / feats[False].std())
    assert ratio == pytest.approx(1.5, rel=0.1)


def test_static_scene_ignores_it():
    lines = [t.detach().clone() for t in _field(DensePlaneConfig(), static=True, dynamic=False).lines.texels]
    ref = [t.detach() for t in _field(DensePlaneConfig(), static=False, dynamic=False).lines.texels]
    for a, b in zip(lines, ref):
        torch.testing.assert_close(a, b)  # TensoRF's random lines, the same draws
