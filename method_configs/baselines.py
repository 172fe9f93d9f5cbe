"""The baselines: TensoRF VM (static scenes) and HexPlane (dynamic scenes), with their presets.

``paper`` presets reproduce the published settings per dataset family (DaReNeRF supplementary E; TensoRF's
lego/flower configs; HexPlane's dnerf_slim / nv3d configs). ``quick`` presets are sized so a
100x100 scene trains in about 10 minutes on 2 CPU cores (measured figures in BENCHMARKS.md).

DaReNeRF (method_configs/darenerf.py) starts from these configs and changes only ``model.field.planes``.
"""

from __future__ import annotations

import dataclasses

from darenerf_plugin.data.datamanager import DataManagerConfig
from darenerf_plugin.data.importance import HierarchicalSamplerConfig
from darenerf_plugin.data.scene import SceneInfo
from darenerf_plugin.engine.train_config import OptimizerConfig, TrainConfig
from darenerf_plugin.fields.mlp import ColorMLPConfig
from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.models.radiance import GridScheduleConfig, OccupancyConfig, RadianceModelConfig
from darenerf_plugin.registry import MethodSpecification


# Quick presets of the forward-facing families, sized from single-thread CPU seconds per step at batch 1024 and
# 64 NDC samples before any empty-space skipping: shelf (200x150, 21 views) 0.25-0.28 s, kitchen (128x96, 5 x 30
# frames) 0.33-0.37 s; with two threads and the occupancy grid culling, about 10 minutes in all.
QUICK_LLFF_STEPS = 3000
QUICK_PLENOPTIC_STEPS = 2500
# Occlusion loss of the quick video preset (FreeNeRF; not in the paper, whose rigs have 18-21 cameras). With 5
# training cameras both methods park density just behind the near plane, where each camera explains its own view
# and the others do not see it; the test PSNR follows how far in front of the scene the expected depth sits. On the
# studio rig (2 seeds, 30 frames of cam00) 0.01 took DaReNeRF from 25.3 to 28.0 dB and HexPlane from 24.6 to 28.5
# dB (BENCHMARKS.md, "Video rigs: floaters in front of the cameras"); the same value for both methods.
QUICK_PLENOPTIC_OCCLUSION = 0.01
QUICK_NDC_SAMPLES = 64  # NDC rays cross the whole frustum: the grid rule would give ~230 (64^3) to ~700 (192^3)
QUICK_BATCH = 1024
# Quick NeRF-synthetic preset: 4000 steps of batch 2048. Ten minutes of training on toys (2 threads) reach step
# 2175 and 33.6 dB (BENCHMARKS.md); the whole schedule takes about 19 minutes there.
QUICK_STATIC_STEPS = 4000
# Both quick NeRF-synthetic / D-NeRF schedules place their upsamplings and occupancy updates at the paper preset's
# fractions of a run of this length (the D-NeRF preset then stops earlier, at QUICK_DYNAMIC_STEPS).
QUICK_SCHEDULE_STEPS = 4000


def scaled(steps: tuple[int, ...], factor: float) -> tuple[int, ...]:
    return tuple(int(round(s * factor)) for s in steps)


def static_family(scene: SceneInfo) -> str:
    """The static preset family: the parser's family when we have settings for it, else by the capture type."""
    if scene.family in ("blender", "llff"):
        return scene.family
    return "llff" if scene.forward_facing else "blender"


def dynamic_family(scene: SceneInfo) -> str:
    if scene.family in ("dnerf", "plenoptic"):
        return scene.family
    return "plenoptic" if scene.forward_facing else "dnerf"


def tensorf_config(preset: str, scene: SceneInfo) -> TrainConfig:
    """TensoRF VM on a static scene."""
    family = static_family(scene)
    if family == "llff":
        # TensoRF flower.txt / supplementary E.3 (VM-96 at 640^3): relu density, no PE, TV on planes and lines
        field = PlaneFieldConfig(density_components=(16, 4, 4), app_components=(48, 12, 12),
                                 density_basis="sum", density_activation="relu",
                                 tv_spatial=1e-2, tv_temporal=1e-3, tv_time_axis_ratio=1.0,
                                 mlp=ColorMLPConfig(feature_pe=0, view_pe=0))
        grid = GridScheduleConfig(init_voxels=128**3, final_voxels=640**3, upsample_steps=(2000, 3000, 4000, 5500))
        occ = OccupancyConfig(update_steps=(2500, 4000, 6000, 11000, 16000, 21000), shrink_box=False)
        steps = 30000  # supplementary E.3: 30k steps for all static sets (TensoRF's flower.txt has 25k)
        model = RadianceModelConfig(field=field, grid=grid, occupancy=occ)
    else:
        # TensoRF lego.txt / supplementary E.3 (VM-192 at 300^3); alpha masks at the supplementary's steps
        field = PlaneFieldConfig(density_components=(16, 16, 16), app_components=(48, 48, 48),
                                 density_basis="sum", l1_density=8e-5, l1_density_after_occupancy=4e-5)
        grid = GridScheduleConfig(init_voxels=128**3, final_voxels=300**3, upsample_steps=(2000, 3000, 4000, 5500, 7000))
        occ = OccupancyConfig(update_steps=(2000, 4000, 6000, 11000, 16000, 26000))
        steps = 30000
        model = RadianceModelConfig(field=field, grid=grid, occupancy=occ)
    cfg = TrainConfig(method_name="tensorf", preset=preset, max_steps=steps, model=model,
                      datamanager=DataManagerConfig(batch_size=4096),
                      optim=OptimizerConfig(reset_on_upsample=True))
    if preset == "quick":
        cfg = _quick_llff(cfg) if family == "llff" else _quick_static(cfg, family)
    return cfg


def _quick_static(cfg: TrainConfig, family: str) -> TrainConfig:
    """A 100x100 scene on 2 CPU cores: a smaller grid and batch, the same schedule shape (the upsamplings and
    alpha masks at 1.5x the paper's fractions of the run, all done by step 1400)."""
    m = cfg.model
    assert isinstance(m, RadianceModelConfig)
    steps = QUICK_STATIC_STEPS
    f = QUICK_SCHEDULE_STEPS / cfg.max_steps
    m.grid = dataclasses.replace(m.grid, init_voxels=64**3, final_voxels=(200 if family == "blender" else 256) ** 3,
                                 upsample_steps=scaled(m.grid.upsample_steps, f * 1.5))
    m.occupancy = dataclasses.replace(m.occupancy, update_steps=scaled(m.occupancy.update_steps[:3], f * 1.5))
    cfg.max_steps = steps
    cfg.datamanager.batch_size = 2048
    return cfg


def _quick_llff(cfg: TrainConfig) -> TrainConfig:
    """~10 minutes on 2 CPU cores for a ~200x150, ~20-image LLFF scene (the shelf): NDC rays cross the whole
    frustum, so the sample count per ray is fixed (not the grid rule's ~230 at 64^3) and the occupancy grid starts
    skipping empty space early; the same schedule shape as the paper preset, compressed."""
    m = cfg.model
    assert isinstance(m, RadianceModelConfig)
    steps = QUICK_LLFF_STEPS
    f = steps / cfg.max_steps
    m.grid = dataclasses.replace(m.grid, init_voxels=64**3, final_voxels=192**3,
                                 upsample_steps=scaled(m.grid.upsample_steps, f * 2))
    m.occupancy = dataclasses.replace(m.occupancy, update_steps=scaled(m.occupancy.update_steps[:4], f * 2))
    m.ndc_samples = QUICK_NDC_SAMPLES
    cfg.max_steps = steps
    cfg.datamanager.batch_size = QUICK_BATCH
    return cfg


# HexPlane binarises its emptiness voxels at alpha 1e-3 (TensoRF's alpha masks use 1e-4). The quick presets keep
# 1e-4: their schedules were measured with it, and on small, short runs a lower threshold culls less real content.
HEXPLANE_EMPTINESS_THRESHOLD = 1e-3
QUICK_EMPTINESS_THRESHOLD = 1e-4


def hexplane_config(preset: str, scene: SceneInfo) -> TrainConfig:
    """HexPlane (Slim: multiply-concat fusion, plain density) on a dynamic scene."""
    family = dynamic_family(scene)
    if family == "plenoptic":
        # HexPlane nv3d.yaml components and activation; DaReNeRF's schedule (supplementary E.1): 64^3 -> 512^3 at
        # 20k/40k/70k, emptiness at 30k/50k/80k, 100k steps, TV 1e-5 spatial / 2e-5 spatio-temporal
        # tv_time_axis_ratio stays HexPlane's 2 (TV_t_s_ratio): the time-axis differences of the spatio-temporal
        # planes count twice on top of the supplementary's 2e-5. The supplementary does not say whether DaReNeRF
        # kept HexPlane's ratio; --model.field.tv-time-axis-ratio 1 gives the literal reading.
        field = PlaneFieldConfig(density_components=(24, 24, 24), app_components=(48, 48, 48),
                                 density_activation="relu", tv_spatial=1e-5, tv_temporal=2e-5,
                                 mlp=ColorMLPConfig(feature_pe=0, view_pe=0))
        # time grid 31 -> 300 as HexPlane nv3d.yaml (the supplementary gives none); log-spaced over the three
        # upsamplings that is 67 -> 144 -> 300, HexPlane's 66 -> 141 -> 300
        grid = GridScheduleConfig(init_voxels=64**3, final_voxels=512**3, upsample_steps=(20000, 40000, 70000),
                                  time_init=31, time_final=300)
        occ = OccupancyConfig(update_steps=(30000, 50000, 80000), shrink_box=False,
                              threshold=HEXPLANE_EMPTINESS_THRESHOLD)
        steps = 100000
        # DyNeRF hierarchical training as DaReNeRF runs it (supplementary E.1): ISG gamma 0.02 on keyframes
        # (10k), ISG gamma 0.02 (50k), IST with floor 0.2 (40k); keyframes every 30 frames (HexPlane key_f_num).
        # One weight per 2x2 block at 1352x1014, as K-Planes' recipe (weights at 4x down, used at 2x): 0.4 GB of
        # float32 running sums per camera and weight kind instead of 1.6 GB
        sampler = HierarchicalSamplerConfig(stage_fractions=(0.1, 0.5, 0.4), isg_gamma_stage1=0.02,
                                            isg_gamma_stage2=0.02, ist_alpha=0.2, keyframe_every=30, weight_block=2)
    else:
        # HexPlane dnerf_slim.yaml / supplementary E.2: R = 48 / 24, 32^3 -> 200^3 at 3k/6k/9k, emptiness at
        # 4k/8k/10k, 25k steps, TV 1e-4 (HexPlane default), time grid 16 -> 24
        field = PlaneFieldConfig(density_components=(24, 24, 24), app_components=(48, 48, 48),
                                 tv_spatial=1e-4, tv_temporal=1e-4)
        grid = GridScheduleConfig(init_voxels=32**3, final_voxels=200**3, upsample_steps=(3000, 6000, 9000),
                                  time_init=16, time_final=24)
        occ = OccupancyConfig(update_steps=(4000, 8000, 10000), shrink_box=False,
                              threshold=HEXPLANE_EMPTINESS_THRESHOLD)
        steps = 25000
        sampler = None
    model = RadianceModelConfig(field=field, grid=grid, occupancy=occ)
    dm = DataManagerConfig(batch_size=4096) if sampler is None else DataManagerConfig(batch_size=4096, sampler=sampler)
    cfg = TrainConfig(method_name="hexplane", preset=preset, max_steps=steps, model=model,
                      datamanager=dm, optim=OptimizerConfig(reset_on_upsample=False))
    if preset == "quick":
        cfg = _quick_plenoptic(cfg, scene) if family == "plenoptic" else _quick_dynamic(cfg, scene)
    return cfg


# Quick D-NeRF-family preset. Plane learning rate and TV were chosen on the bundled twister scene (1500-step runs,
# 20 test views, one thread; commands in BENCHMARKS.md): lr 0.02 (HexPlane's) -> 26.90 dB, 0.04 -> 27.36 dB,
# 0.08 -> 26.74 dB; with lr 0.04, TV 1e-4 -> 27.36 dB and 1e-3 -> 27.41 dB. A short run needs the larger step: the
# exponential decay to 0.1x leaves a 25k-step run ten times the steps at each learning rate.
QUICK_DYNAMIC_STEPS = 2400
QUICK_DYNAMIC_LR_GRID = 0.04
QUICK_DYNAMIC_TV = 1e-3


def _quick_dynamic(cfg: TrainConfig, scene: SceneInfo) -> TrainConfig:
    """~10 minutes on 2 CPU cores for a 100x100, 50-frame D-NeRF scene: 48^3 -> 160^3 with the upsamplings at
    the paper's fractions of a 4000-step run (480 / 960 / 1440), so the final grid trains for ~1000 steps."""
    m = cfg.model
    assert isinstance(m, RadianceModelConfig)
    steps = QUICK_DYNAMIC_STEPS
    f = QUICK_SCHEDULE_STEPS / cfg.max_steps
    t_final = max(8, min(m.grid.time_final, scene.num_times // 2))
    m.grid = dataclasses.replace(m.grid, init_voxels=48**3, final_voxels=160**3,
                                 upsample_steps=scaled(m.grid.upsample_steps, f),
                                 time_init=max(4, t_final // 2), time_final=t_final)
    m.occupancy = dataclasses.replace(m.occupancy, update_steps=scaled(m.occupancy.update_steps, f), num_times=8,
                                      threshold=QUICK_EMPTINESS_THRESHOLD)
    m.field.tv_spatial = QUICK_DYNAMIC_TV
    m.field.tv_temporal = QUICK_DYNAMIC_TV
    cfg.optim.lr_grid = QUICK_DYNAMIC_LR_GRID
    cfg.max_steps = steps
    cfg.datamanager.batch_size = 2048
    return cfg


def _quick_plenoptic(cfg: TrainConfig, scene: SceneInfo) -> TrainConfig:
    """~10 minutes on 2 CPU cores for a 128x96, 6-camera, 30-frame video (the kitchen scene): fixed NDC sample
    count (for rigs that get NDC rays; kitchen's 5 training cameras are too few, see DataManagerConfig.ndc_min_cameras,
    so it samples a world-space frustum box by the grid rule), a small grid, time grid about half the frame count,
    the hierarchical sampler with about ten keyframes (the paper's 300 frames / 30), and the occlusion loss
    against floaters in front of the cameras of a small rig."""
    m = cfg.model
    assert isinstance(m, RadianceModelConfig)
    steps = QUICK_PLENOPTIC_STEPS
    f = steps / cfg.max_steps
    t_final = max(8, min(m.grid.time_final, scene.num_times // 2))
    m.grid = dataclasses.replace(m.grid, init_voxels=32**3, final_voxels=128**3,
                                 upsample_steps=scaled(m.grid.upsample_steps, f),
                                 time_init=max(4, t_final // 2), time_final=t_final)
    m.occupancy = dataclasses.replace(m.occupancy, update_steps=scaled(m.occupancy.update_steps, f), num_times=8,
                                      threshold=QUICK_EMPTINESS_THRESHOLD)
    m.ndc_samples = QUICK_NDC_SAMPLES
    m.occlusion_weight = QUICK_PLENOPTIC_OCCLUSION
    sampler = cfg.datamanager.sampler
    assert isinstance(sampler, HierarchicalSamplerConfig)
    cfg.datamanager.sampler = dataclasses.replace(sampler, keyframe_every=max(1, scene.num_times // 10), weight_block=1)
    cfg.max_steps = steps
    cfg.datamanager.batch_size = QUICK_BATCH
    return cfg


tensorf = MethodSpecification(
    make_config=tensorf_config,
    description="TensoRF VM (plane x line) on static scenes: VM-192 for NeRF-synthetic, VM-96 for LLFF",
    scene_kinds=("static",),
    alternatives={"dynamic": "hexplane"},
)

hexplane = MethodSpecification(
    make_config=hexplane_config,
    description="HexPlane (XY.ZT, XZ.YT, YZ.XT planes) on dynamic scenes: D-NeRF and Plenoptic video",
    scene_kinds=("dynamic",),
    alternatives={"static": "tensorf"},
)
