"""What the TV loss smooths: the decoded planes (HexPlane's TV, the default of every parameterisation) or, for DaRe
planes with ``tv_on="coefficients"``, the stored lowpass and oriented subband maps.

Each case computes the field's loss by hand from the planes it should act on, with the time-axis ratio on the
spatio-temporal planes only, so a loss over the wrong maps, the wrong plane order or the ratio on the wrong planes
fails.
"""

from __future__ import annotations

import pytest
import torch

from darenerf_plugin.fields.base import FieldContext
from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.kernels.regularizers import total_variation
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig

RESO = (8, 12, 16)
TIME_RESO = 8
TV_S, TV_T, RATIO = 3.0, 5.0, 2.0


def _field(planes_cfg, dynamic: bool = True):
    torch.manual_seed(0)
    cfg = PlaneFieldConfig(planes=planes_cfg, density_components=(2, 2, 2), app_components=(3, 3, 3),
                           tv_spatial=TV_S, tv_temporal=TV_T, tv_time_axis_ratio=RATIO, init_scale=0.5)
    return cfg.setup(context=FieldContext(dynamic=dynamic, num_times=8, grid_reso=RESO, time_reso=TIME_RESO))


def _coefficient_maps(planes, index: int) -> list[torch.Tensor]:
    lo, hs = planes.lowpass[index], list(planes.highpass[index])  # the stored maps (unmasked)
    maps = [lo]
    for h in hs:  # (1, C, 6, h, w, 2): one (h, w) map per channel, orientation and part
        c, o, hh, ww, two = h.shape[1:]
        maps.append(torch.stack([h[0, i, j, :, :, r] for i in range(c) for j in range(o) for r in range(two)])[None])
    return maps


@pytest.mark.parametrize("planes_cfg", [DensePlaneConfig(), DarePlaneConfig()], ids=["dense", "dare-planes"])
def test_tv_on_the_decoded_planes_by_default(planes_cfg):
    field = _field(planes_cfg)
    st = field.prepare()
    out = field.losses(st, scale=1.0)
    spatial = sum(total_variation(p) for g in ("density", "app") for p in st.planes[g])
    temporal = sum(total_variation(q, RATIO) for g in ("density", "app") for q in st.partners[g])
    assert torch.allclose(out["tv_spatial"], TV_S * spatial, rtol=1e-6)
    assert torch.allclose(out["tv_temporal"], TV_T * temporal, rtol=1e-6)


def test_tv_on_the_coefficients_sums_the_lowpass_and_every_subband_map():
    field = _field(DarePlaneConfig(tv_on="coefficients"))
    with torch.no_grad():  # subbands of their own, so that they are not the transform of a smooth plane
        for hs in field.planes.highpass:
            for h in hs:
                h.copy_(torch.randn_like(h))
    out = field.losses(field.prepare(), scale=1.0)
    # planes 0-5: XY, XZ, YZ of density then appearance; 6-11: their ZT, YT, XT partners
    spatial = sum(total_variation(m) for i in range(6) for m in _coefficient_maps(field.planes, i))
    temporal = sum(total_variation(m, RATIO) for i in range(6, 12) for m in _coefficient_maps(field.planes, i))
    assert torch.allclose(out["tv_spatial"], TV_S * spatial, rtol=1e-6)
    assert torch.allclose(out["tv_temporal"], TV_T * temporal, rtol=1e-6)
    decoded = _field(DarePlaneConfig())  # the same initial planes, TV on what they decode to
    with torch.no_grad():
        for a, b in zip(decoded.parameters(), field.parameters()):
            a.copy_(b)
    assert abs(float(decoded.losses(decoded.prepare(), 1.0)["tv_spatial"].detach()) - float(out["tv_spatial"].detach())) > 1e-3


def test_a_constant_subband_map_is_smooth_as_a_coefficient_map_but_not_as_a_plane():
    """A constant oriented subband decodes to an oscillation: TV on the planes pulls it towards 0, TV on the
    coefficients leaves it alone."""
    grads = {}
    for where in ("planes", "coefficients"):
        field = _field(DarePlaneConfig(tv_on=where))
        with torch.no_grad():
            for lo in field.planes.lowpass:
                lo.fill_(0.3)
            for hs in field.planes.highpass:
                for h in hs:
                    h.fill_(0.1)
        loss = field.losses(field.prepare(), scale=1.0)["tv_spatial"]
        loss.backward()
        grads[where] = (float(loss.detach()), field.planes.highpass[0][0].grad.abs().max().item())
    assert grads["coefficients"] == (0.0, 0.0)
    assert grads["planes"][0] > 1e-3 and grads["planes"][1] > 0


def test_a_static_scene_smooths_its_dense_lines_in_either_domain():
    field = _field(DarePlaneConfig(tv_on="coefficients"), dynamic=False)
    st = field.prepare()
    out = field.losses(st, scale=1.0)
    temporal = sum(total_variation(q, RATIO) for g in ("density", "app") for q in st.partners[g])
    assert torch.allclose(out["tv_temporal"], TV_T * temporal, rtol=1e-6)


def test_with_masks_tv_on_the_coefficients_smooths_the_stored_maps_and_leaves_the_logits_alone():
    """DaReNeRF-S: the TV acts on the stored coefficients, not on the masked ones (a pruned coefficient still
    counts, and no TV gradient reaches the mask logits), so the masks prune for the data and the mask loss only."""
    field = _field(DarePlaneConfig(tv_on="coefficients", masks=True))
    with torch.no_grad():
        for hs in field.planes.highpass:
            for h in hs:
                h.copy_(torch.randn_like(h))
        for m in field.planes.mask_logits():  # prune about half of every map
            m.copy_(torch.randn_like(m))
    out = field.losses(field.prepare(), scale=1.0)
    spatial = sum(total_variation(m) for i in range(6) for m in _coefficient_maps(field.planes, i))
    assert torch.allclose(out["tv_spatial"], TV_S * spatial, rtol=1e-6)
    masked = sum(total_variation(m) for i in range(6) for m in [field.planes.coefficients(i)[0]])
    stored = sum(total_variation(field.planes.lowpass[i]) for i in range(6))
    assert abs(float(masked.detach()) - float(stored.detach())) > 1e-3  # the masks do change the maps
    (out["tv_spatial"] + out["tv_temporal"]).backward()
    assert all(m.grad is None or float(m.grad.abs().max()) == 0.0 for m in field.planes.mask_logits())
