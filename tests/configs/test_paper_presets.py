"""Every value of the ``paper`` presets against the DaReNeRF supplementary, section E (and the upstream configs the
supplementary defers to: HexPlane's dnerf_slim.yaml / nv3d.yaml, TensoRF's lego.txt / flower.txt).

The expected values are written out here by hand from the text, not read from the code, so that changing a preset
value fails this test. Each row cites where the value comes from.
"""

from __future__ import annotations

import dataclasses

import pytest

from darenerf_plugin import registry
from darenerf_plugin.data.importance import HierarchicalSamplerConfig
from darenerf_plugin.data.scene import SceneInfo
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig


def _scene(family: str) -> SceneInfo:
    dynamic = family in ("dnerf", "plenoptic")
    forward = family in ("llff", "plenoptic")
    return SceneInfo(family=family, dynamic=dynamic, forward_facing=forward, has_alpha=not forward,
                     num_times=300 if family == "plenoptic" else (50 if dynamic else 1), image_hw=(400, 400),
                     num_train_images=100, scene_box=((-1.5,) * 3, (1.5,) * 3), near=2.0, far=6.0)


# family -> (methods, expected values). Sources:
#   dnerf:     supplementary E.2 (R 48/24, box 1.5, 32^3 -> 200^3 at 3k/6k/9k, emptiness 4k/8k/10k, 25k steps,
#              lr 0.02 / 0.001, Adam 0.9/0.99); HexPlane dnerf_slim.yaml (time grid 16 -> 24, TV 1e-4, batch 4096,
#              emptiness threshold 1e-3, no LR reset at upsampling)
#   plenoptic: supplementary E.1 (64^3 doubled at 20k/40k/70k to 512^3, emptiness 30k/50k/80k, lr 0.02 / 0.001,
#              TV 1e-5 spatial / 2e-5 spatio-temporal, 100k steps with stages 10k/50k/40k, ISG gamma 0.02 twice,
#              IST 0.2, lambda_m 1e-11); HexPlane nv3d.yaml (components 24 / 48 as D-NeRF here, relu density,
#              no PE, time grid 31 -> 300, keyframes every 30 frames, emptiness threshold 1e-3)
#   blender:   supplementary E.3 (TensoRF VM-192: 16x3 / 48x3, 128^3 -> 300^3 at 2k/3k/4k/5.5k/7k, alpha masks at
#              2k/4k/6k/11k/16k/26k, 30k steps, batch 4096, lr 0.02 / 0.001); TensoRF lego.txt (L1 8e-5 -> 4e-5,
#              LR reset at upsampling, alpha threshold 1e-4)
#   llff:      supplementary E.3 (TensoRF VM-96: 16,4,4 / 48,12,12, 128^3 -> 640^3 at 2k/3k/4k/5.5k, alpha masks at
#              2.5k/4k/6k/11k/16k/21k, 30k steps); TensoRF flower.txt (relu density, no PE, TV 1e-2 / 1e-3)
EXPECTED = {
    "dnerf": (("hexplane", "darenerf", "darenerf-s"), {
        "max_steps": 25000, "batch_size": 4096,
        "density_components": (24, 24, 24), "app_components": (48, 48, 48),
        "init_voxels": 32**3, "final_voxels": 200**3, "upsample_steps": (3000, 6000, 9000),
        "time_init": 16, "time_final": 24,
        "occupancy_steps": (4000, 8000, 10000), "occupancy_threshold": 1e-3, "shrink_box": False,
        "tv_spatial": 1e-4, "tv_temporal": 1e-4, "tv_time_axis_ratio": 2.0,
        "lr_grid": 0.02, "lr_net": 1e-3, "betas": (0.9, 0.99), "lr_decay_ratio": 0.1, "reset_on_upsample": False,
        "density_activation": "softplus", "feature_pe": 2, "view_pe": 2, "mask_weight": 1e-11, "sampler": None,
        "occlusion_weight": 0.0, "lowpass_lr_scale": 1.0, "highpass_lr_scale": 1.0,
    }),
    "plenoptic": (("hexplane", "darenerf", "darenerf-s"), {
        "max_steps": 100000, "batch_size": 4096,
        "density_components": (24, 24, 24), "app_components": (48, 48, 48),
        "init_voxels": 64**3, "final_voxels": 512**3, "upsample_steps": (20000, 40000, 70000),
        "time_init": 31, "time_final": 300,
        "occupancy_steps": (30000, 50000, 80000), "occupancy_threshold": 1e-3, "shrink_box": False,
        "tv_spatial": 1e-5, "tv_temporal": 2e-5, "tv_time_axis_ratio": 2.0,
        "lr_grid": 0.02, "lr_net": 1e-3, "betas": (0.9, 0.99), "lr_decay_ratio": 0.1, "reset_on_upsample": False,
        "density_activation": "relu", "feature_pe": 0, "view_pe": 0, "mask_weight": 1e-11,
        "sampler": {"stage_fractions": (0.1, 0.5, 0.4), "isg_gamma_stage1": 0.02, "isg_gamma_stage2": 0.02,
                    "ist_alpha": 0.2, "keyframe_every": 30},
        "occlusion_weight": 0.0, "lowpass_lr_scale": 1.0, "highpass_lr_scale": 1.0,
    }),
    "blender": (("tensorf", "darenerf", "darenerf-s"), {
        "max_steps": 30000, "batch_size": 4096,
        "density_components": (16, 16, 16), "app_components": (48, 48, 48),
        "init_voxels": 128**3, "final_voxels": 300**3, "upsample_steps": (2000, 3000, 4000, 5500, 7000),
        "occupancy_steps": (2000, 4000, 6000, 11000, 16000, 26000), "occupancy_threshold": 1e-4,
        "shrink_box": True, "tv_spatial": 0.0, "tv_temporal": 0.0, "l1_density": 8e-5,
        "l1_density_after_occupancy": 4e-5,
        "lr_grid": 0.02, "lr_net": 1e-3, "betas": (0.9, 0.99), "lr_decay_ratio": 0.1, "reset_on_upsample": True,
        "density_activation": "softplus", "feature_pe": 2, "view_pe": 2, "mask_weight": 2.5e-11, "sampler": None,
        "occlusion_weight": 0.0, "lowpass_lr_scale": 1.0, "highpass_lr_scale": 1.0,
    }),
    "llff": (("tensorf", "darenerf", "darenerf-s"), {
        "max_steps": 30000, "batch_size": 4096,
        "density_components": (16, 4, 4), "app_components": (48, 12, 12),
        "init_voxels": 128**3, "final_voxels": 640**3, "upsample_steps": (2000, 3000, 4000, 5500),
        "occupancy_steps": (2500, 4000, 6000, 11000, 16000, 21000), "occupancy_threshold": 1e-4,
        "shrink_box": False, "tv_spatial": 1e-2, "tv_temporal": 1e-3, "tv_time_axis_ratio": 1.0,
        "lr_grid": 0.02, "lr_net": 1e-3, "betas": (0.9, 0.99), "lr_decay_ratio": 0.1, "reset_on_upsample": True,
        "density_activation": "relu", "feature_pe": 0, "view_pe": 0, "mask_weight": 2.5e-11, "sampler": None,
        "occlusion_weight": 0.0, "lowpass_lr_scale": 1.0, "highpass_lr_scale": 1.0,
    }),
}

CASES = [(family, method) for family, (methods, _) in EXPECTED.items() for method in methods]


def _actual(cfg) -> dict:
    m, f = cfg.model, cfg.model.field
    s = cfg.datamanager.sampler
    planes = f.planes
    return {
        "max_steps": cfg.max_steps, "batch_size": cfg.datamanager.batch_size,
        "density_components": f.density_components, "app_components": f.app_components,
        "init_voxels": m.grid.init_voxels, "final_voxels": m.grid.final_voxels,
        "upsample_steps": m.grid.upsample_steps, "time_init": m.grid.time_init, "time_final": m.grid.time_final,
        "occupancy_steps": m.occupancy.update_steps, "occupancy_threshold": m.occupancy.threshold,
        "shrink_box": m.occupancy.shrink_box,
        "tv_spatial": f.tv_spatial, "tv_temporal": f.tv_temporal, "tv_time_axis_ratio": f.tv_time_axis_ratio,
        "l1_density": f.l1_density, "l1_density_after_occupancy": f.l1_density_after_occupancy,
        "lr_grid": cfg.optim.lr_grid, "lr_net": cfg.optim.lr_net, "betas": cfg.optim.betas,
        "lr_decay_ratio": cfg.optim.lr_decay_ratio, "reset_on_upsample": cfg.optim.reset_on_upsample,
        "density_activation": f.density_activation, "feature_pe": f.mlp.feature_pe, "view_pe": f.mlp.view_pe,
        "mask_weight": planes.mask_weight if isinstance(planes, DarePlaneConfig) else None,
        "sampler": ({k: getattr(s, k) for k in ("stage_fractions", "isg_gamma_stage1", "isg_gamma_stage2",
                                                "ist_alpha", "keyframe_every")}
                    if isinstance(s, HierarchicalSamplerConfig) else None),
        "occlusion_weight": m.occlusion_weight,
        "lowpass_lr_scale": cfg.optim.lowpass_lr_scale, "highpass_lr_scale": cfg.optim.highpass_lr_scale,
    }


def _mismatches(actual: dict, expected: dict) -> dict:
    return {k: (actual[k], v) for k, v in expected.items() if actual[k] != v}


@pytest.mark.parametrize(("family", "method"), CASES)
def test_paper_preset_values_follow_supplementary_e(family, method):
    cfg = registry.method(method).make_config("paper", _scene(family))
    expected = dict(EXPECTED[family][1])
    if method in ("hexplane", "tensorf"):
        expected["mask_weight"] = None  # the baselines have dense planes
    wrong = _mismatches(_actual(cfg), expected)
    assert not wrong, f"{method} paper preset on {family}: (actual, expected) {wrong}"


@pytest.mark.parametrize(("family", "method"), CASES)
def test_paper_preset_planes_and_masks(family, method):
    """The DaRe planes of the paper presets: level 1, near_sym_a (supplementary D.2); masks only for DaReNeRF-S."""
    planes = registry.method(method).make_config("paper", _scene(family)).model.field.planes
    if method in ("hexplane", "tensorf"):
        assert isinstance(planes, DensePlaneConfig)
        return
    assert isinstance(planes, DarePlaneConfig)
    assert (planes.levels, planes.biort) == (1, "near_sym_a")
    assert planes.masks == (method == "darenerf-s")


@pytest.mark.parametrize("method", ["hexplane", "darenerf", "darenerf-s"])
def test_quick_video_preset_has_the_occlusion_loss_for_every_method(method):
    """The quick Plenoptic preset adds the occlusion loss (not in the paper; BENCHMARKS.md "Video rigs"), with the
    same weight and range for DaReNeRF and its baseline; the quick D-NeRF preset does not."""
    video = registry.method(method).make_config("quick", _scene("plenoptic")).model
    assert (video.occlusion_weight, video.occlusion_fraction) == (0.01, 0.1)
    assert registry.method(method).make_config("quick", _scene("dnerf")).model.occlusion_weight == 0.0


@pytest.mark.parametrize("family", list(EXPECTED))
def test_quick_presets_put_dare_tv_on_the_coefficients_for_video_and_llff(family):
    """DaReNeRF's quick Plenoptic preset takes TV on the stored coefficient maps at 10x the paper's weights (1e-4 /
    2e-4; BENCHMARKS.md "Video rigs: TV on the coefficient maps"), its quick LLFF preset on the coefficient maps at
    TensoRF's weights (BENCHMARKS.md "Static forward-facing scene at equal steps"); the baselines keep their weights,
    and the D-NeRF and NeRF-synthetic families keep TV on the decoded planes at the baseline's weights."""
    methods, values = EXPECTED[family]
    base = registry.method(methods[0]).make_config("quick", _scene(family)).model.field
    for method in methods[1:]:
        field = registry.method(method).make_config("quick", _scene(family)).model.field
        if family == "plenoptic":
            assert (base.tv_spatial, base.tv_temporal) == (values["tv_spatial"], values["tv_temporal"]) == (1e-5, 2e-5)
            assert (field.planes.tv_on, field.tv_spatial, field.tv_temporal) == ("coefficients", 1e-4, 2e-4), method
        elif family == "llff":
            assert (base.tv_spatial, base.tv_temporal) == (values["tv_spatial"], values["tv_temporal"]) == (1e-2, 1e-3)
            assert (field.planes.tv_on, field.tv_spatial, field.tv_temporal) == ("coefficients", 1e-2, 1e-3), method
        else:
            assert (field.planes.tv_on, field.tv_spatial, field.tv_temporal) == \
                ("planes", base.tv_spatial, base.tv_temporal), (family, method)
        # the paper presets keep the paper's TV on the decoded planes
        paper = registry.method(method).make_config("paper", _scene(family)).model.field
        assert (paper.planes.tv_on, paper.tv_spatial) == ("planes", values["tv_spatial"]), (family, method)


def test_a_changed_preset_value_is_reported():
    """The comparison of the test above can fail: one changed value is exactly what it reports."""
    cfg = registry.method("hexplane").make_config("paper", _scene("dnerf"))
    cfg.model.grid = dataclasses.replace(cfg.model.grid, upsample_steps=(3000, 6000, 9001))
    expected = dict(EXPECTED["dnerf"][1], mask_weight=None)
    assert _mismatches(_actual(cfg), expected) == {"upsample_steps": ((3000, 6000, 9001), (3000, 6000, 9000))}


@pytest.mark.parametrize(("family", "preset", "dense", "dare"), [
    ("dnerf", "paper", 199, 200), ("dnerf", "quick", 159, 160), ("plenoptic", "paper", 511, 512),
    ("blender", "paper", 299, 300)])
def test_final_plane_sizes_of_dense_and_dtcwt_planes(family, preset, dense, dare):
    """The sizes the README gives for the even rounding of DaRe planes: the final grid of the paper preset is
    TensoRF's N_to_reso size of the last scheduled voxel count for dense planes and that size rounded up to even for level-1 DTCWT planes (cubic
    box)."""
    import torch

    from darenerf_plugin.models.radiance import log_schedule, voxels_to_reso

    cfg = registry.method("darenerf").make_config(preset, _scene(family))
    box = torch.tensor([[-1.5] * 3, [1.5] * 3])
    g = cfg.model.grid  # the model's voxel schedule: log-spaced and rounded, as TensoRF's N_voxel_list
    n = voxels_to_reso(log_schedule(g.init_voxels, g.final_voxels, len(g.upsample_steps))[-1], box)[0]
    assert (n, cfg.model.field.planes.round_size(n)) == (dense, dare)
    assert DensePlaneConfig().round_size(n) == dense


@pytest.mark.parametrize("family", list(EXPECTED))
def test_quick_presets_train_the_wavelet_subbands_at_a_quarter_of_the_grid_rate(family):
    """DaReNeRF's quick presets scale the oriented subbands' rate by 0.25 in every family (BENCHMARKS.md, "Where
    DaReNeRF's fitting deficit comes from"); its paper presets and the baselines keep the one rate."""
    methods, _ = EXPECTED[family]
    for method in methods:
        quick = registry.method(method).make_config("quick", _scene(family)).optim
        assert quick.highpass_lr_scale == (1.0 if method in ("hexplane", "tensorf") else 0.25), method
        assert quick.lowpass_lr_scale == 1.0
