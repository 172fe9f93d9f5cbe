"""DaReNeRF and DaReNeRF-S: the baseline of the scene's kind with the planes stored as DTCWT coefficients.

On a dynamic scene the config is HexPlane's, on a static one TensoRF VM's (supplementary E.2 / E.3: "we followed
the experimental settings of TensoRF"), and the only difference is ``model.field.planes`` -- the plane
parameterisation. A test checks that setting it back to the dense grid gives exactly the baseline's parameters.
"""

from __future__ import annotations

from darenerf_plugin.data.scene import SceneInfo
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.method_configs.baselines import dynamic_family, hexplane_config, static_family, tensorf_config
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.registry import MethodSpecification

# lambda_m: supplementary E.1 (dynamic scenes) and table S6's chosen setting (static scenes, 94.2 % sparsity)
MASK_WEIGHT = {"dynamic": 1e-11, "static": 2.5e-11}
# The quick preset's lambda_m follows the preset's plane learning rate. With Adam (eps 1e-8) a logit that the data
# barely moves drifts by about lr * lambda / (lambda + eps) per step, so what decides whether a short run prunes is
# the product lambda * lr_grid, not lambda alone. At the paper's 1e-11 the drift is 1e-3 lr, and in a few thousand
# steps no logit falls from its initial +1 to below 0 (measured: kept fraction 1.0 after 300 steps on twister). The
# product 2.8e-11 is measured on the D-NeRF, NeRF-synthetic and video families (LLFF has its own, below), with the
# model file measured against DaReNeRF's dense size (BENCHMARKS.md, "DaReNeRF-S's size against DaReNeRF's dense
# model"): 7e-10 at D-NeRF's lr 0.04 (step 1000, seeds 42 / 1: twister -0.11 / +0.13 dB at 0.82 %,
# pinwheel +0.32 / +0.33 dB at 0.66 %; the earlier 2e-11's 5e-10 left twister's file at 1.08 %), 1.4e-9 at the
# static and video rate 0.02 (toys -0.10 / -0.02 dB at 0.88 %; on the videos no one weight met both goals on both
# rigs: at 1.4e-9 kitchen -0.31 / -2.78 dB at 1.07 %, studio -0.66 / -0.96 dB at 0.51 % (two seeds each); at 1e-9
# studio -0.28 dB at 0.89 %, kitchen's file 1.8 %). Half of 2e-11 prunes nothing in the run: 5e-10 at lr 0.02 kept
# 99.9 % on toys at step 1000 and 99.6 % on kitchen after all 2500 steps.
QUICK_MASK_RATE = 2.8e-11
# LLFF: the product 2.8e-11 (1.4e-9 at lr 0.02) over-prunes every LLFF-format scene measured; 7.6e-12 (3.8e-10 at
# 0.02) keeps them at the goal, inside it on the shelf in three seeds of four and on both stills (`darenerf-eval
# --run RUN --compressed`, against DaReNeRF of the same seed; the model file's default 6 / 5 bits): the shelf at
# 1.4e-9 -2.03 dB at 0.31 % (7 / 6 bits), at 3.8e-10 -0.27 +- 0.01 dB at 0.94 % (seeds 0-2; the shelf report's
# seed 42 at two threads -0.38 dB at 0.92 %; 4e-10 at 7 / 6 bits -0.31 +- 0.04 dB at 0.94 %); the stills of the
# two video rigs (benchmarks/make_rig_still.py, frame 0, seed 0) at 1.4e-9 kitchen -0.92 dB at 0.32 %, studio
# -0.34 dB at 0.20 % (7 / 6 bits), at 3.8e-10 kitchen +0.36 dB at 0.69 %, studio +3.58 dB at 0.72 % (5 training
# views: the masks regularise what dense planes overfit; BENCHMARKS.md, "DaReNeRF-S on LLFF-format scenes", "The
# bit depths against the mask weight").
QUICK_MASK_RATE_BY_FAMILY = {"llff": 7.6e-12}


def quick_mask_weight(lr_grid: float, family: str = "") -> float:
    """lambda_m of the quick presets for the preset's plane learning rate and scene family (see QUICK_MASK_RATE).
    It is fixed when the config is built: a run that changes ``--optim.lr-grid`` keeps it, and can set
    ``--model.field.planes.mask-weight`` to match."""
    rate = QUICK_MASK_RATE_BY_FAMILY.get(family, QUICK_MASK_RATE)
    # to 6 significant digits, so that config.json says 1.4e-09 rather than 1.4000000000000001e-09
    return float(f"{rate / lr_grid:.6g}")


# Learning-rate scale of the wavelet subbands in DaReNeRF's quick presets (--optim.highpass-lr-scale; the only
# setting besides the planes in which DaReNeRF differs from its baseline, and one dense planes have no parameters
# for). At the planes' rate, Adam's steps on the 12 subband maps move the decoded planes further than the lowpass
# does (twister, step 1000: RMS 6.7e-4 per step from the subbands, 4.8e-4 from the lowpass, 5.5e-4 for HexPlane's
# texels), and they are mostly batch noise; DaReNeRF then fitted the training rays 0.65-0.80 dB worse than
# HexPlane before the first upsampling. With the subbands frozen, or at 0.25 of the rate, that deficit is gone and
# the test PSNR at 1200 steps rises from 26.92 to 27.29 dB, above HexPlane's 27.08 (BENCHMARKS.md, "Where
# DaReNeRF's fitting deficit comes from"). The paper presets keep the paper's one rate for all coefficients.
QUICK_HIGHPASS_LR_SCALE = 0.25

# Where the quick presets' TV acts for DaReNeRF, and at what multiple of the baseline's weights. On the decoded planes
# TV's high-frequency gradient reaches the level-1 lowpass only through the synthesis lowpass filter, so it barely
# smooths the lowpass map; on the stored coefficient maps (--model.field.planes.tv-on coefficients) the lowpass is
# smoothed directly, as the baseline's texels are.
# * Video: ten times the paper's weights (1e-4 spatial / 2e-4 spatio-temporal). On the decoded planes raising TV left
#   DaReNeRF where it was (kitchen seed 1: 27.88 / 27.64 / 28.12 dB at 1x / 10x / 100x); on the coefficient maps ten
#   times the weight raised DaReNeRF in all six video runs (kitchen +0.18 / +2.92 / +0.09, studio +0.25 / +0.19 /
#   +0.33 dB at seeds 42 / 1 / 2; at 1x the domain made no difference). HexPlane was given the same two weights: ten
#   times raised it on kitchen (-0.19 / +2.35 / +0.35) and lowered it on studio on average (-0.04 / -0.32 / +0.03),
#   so its preset keeps the paper's (BENCHMARKS.md, "Video rigs: TV on the coefficient maps"). One multiple for both
#   axes: the temporal weight alone back at the paper's is higher on studio's fast motion (+0.36 +- 0.18 dB) and lower
#   on kitchen's still wall (-0.85 +- 0.25 with the occlusion warm-up), so neither rig's choice is a default
#   ("Video rigs: the temporal TV weight, both methods"). A hundred times raises both methods on average on both
#   rigs, not in every seed (DaReNeRF: kitchen seed 42 -0.31 dB), so it is not the default either ("Video rigs: TV
#   at a hundred times the paper's, both methods").
# * LLFF: the baseline's weights (TensoRF's 1e-2 planes / 1e-3 lines; the lines are dense in both methods). On the
#   shelf the coefficient maps raise DaReNeRF at every evaluation of all three seeds (+0.05 to +0.20 dB; +0.08 / +0.05
#   / +0.08 at the end; DaReNeRF - TensoRF -0.06 +- 0.02 dB, from -0.13 +- 0.01), and ten times the weight lowers
#   both methods by about 1.4-1.5 dB (seed 0; BENCHMARKS.md, "Static forward-facing scene at equal steps: DaReNeRF
#   against TensoRF on the shelf"). One LLFF scene: the domain's effect is the one measured on the video rigs. Its
#   cost: TV over four times the values, a DaReNeRF step 1.72x TensoRF's at two threads against 1.51x ("The shelf
#   report").
# The D-NeRF and NeRF-synthetic quick presets keep TV on the decoded planes (on the coefficients at 1x twister and
# pinwheel were level: +0.02 / +0.09 dB at 2400, +0.09 / -0.17 at 1200, one seed each; TensoRF's NeRF-synthetic
# preset has no TV). DaReNeRF-S takes the same TV (it is DaReNeRF with masks), and
# on the videos it then falls 0.3-2.8 dB below DaReNeRF ("DaReNeRF-S with the coefficient TV on the videos",
# "DaReNeRF-S's size against DaReNeRF's dense model").
QUICK_COEFFICIENT_TV = {"plenoptic": 10.0, "llff": 1.0}
"""Families whose quick DaReNeRF preset puts TV on the coefficient maps, and the multiple of the baseline's weights."""


def _dare(preset: str, scene: SceneInfo, masks: bool) -> TrainConfig:
    cfg = (hexplane_config if scene.dynamic else tensorf_config)(preset, scene)
    cfg.method_name = "darenerf-s" if masks else "darenerf"
    family = dynamic_family(scene) if scene.dynamic else static_family(scene)
    weight = quick_mask_weight(cfg.optim.lr_grid, family) if preset == "quick" else MASK_WEIGHT[scene.kind]
    cfg.model.field.planes = DarePlaneConfig(masks=masks, mask_weight=weight)  # type: ignore[attr-defined]
    if preset == "quick":
        cfg.optim.highpass_lr_scale = QUICK_HIGHPASS_LR_SCALE
        if family in QUICK_COEFFICIENT_TV:
            field = cfg.model.field
            field.planes.tv_on = "coefficients"  # type: ignore[attr-defined]
            field.tv_spatial *= QUICK_COEFFICIENT_TV[family]
            field.tv_temporal *= QUICK_COEFFICIENT_TV[family]
    return cfg


def darenerf_config(preset: str, scene: SceneInfo) -> TrainConfig:
    """DaReNeRF: HexPlane (dynamic) or TensoRF VM (static) with DTCWT-coefficient planes."""
    return _dare(preset, scene, masks=False)


def darenerf_s_config(preset: str, scene: SceneInfo) -> TrainConfig:
    """DaReNeRF-S: DaReNeRF with trainable straight-through masks on the coefficients."""
    return _dare(preset, scene, masks=True)


darenerf = MethodSpecification(
    make_config=darenerf_config,
    description="DaReNeRF: planes as DTCWT coefficients (6 oriented complex subbands); HexPlane or TensoRF VM fusion",
)

darenerf_s = MethodSpecification(
    make_config=darenerf_s_config,
    description="DaReNeRF-S: DaReNeRF with trainable coefficient masks and a compressed model file",
)
