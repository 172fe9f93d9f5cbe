"""The grid radiance model of TensoRF / HexPlane / DaReNeRF: box-clipped stratified sampling, an occupancy grid
that skips empty space, a field, and volume rendering.

Per batch: clip rays to the scene box; place samples every ``step_ratio`` voxels with a per-ray random offset;
drop samples in empty voxels; evaluate density on the surviving samples only; compute weights; evaluate colour
only where the weight exceeds ``weight_threshold`` (TensoRF / HexPlane's ``rayMarch_weight_thres`` = 1e-4); composite.
The coarse-to-fine schedule (grid upsampling, occupancy updates, box shrinking) runs in :meth:`before_step`; it is
a pure function of the step, so a resumed run replays nothing and only reloads the stored state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from darenerf_plugin.configs.base import builds
from darenerf_plugin.configs.checks import at_least
from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.fields.base import Field, FieldConfig, FieldContext
from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.kernels.rays import ray_box_intersect
from darenerf_plugin.kernels.sampling import samples_for_box, stratified_samples
from darenerf_plugin.kernels.volume import composite, distortion_loss, render_weights
from darenerf_plugin.models.base import Loss, Model, ModelConfig, ModelContext, per_step, ray_mean
from darenerf_plugin.models.occupancy import OccupancyGrid


EARLY_STOP_SEGMENT = 32
"""Valid samples per ray per density segment of the early-stop march (:attr:`RadianceModelConfig.render_early_stop`):
short enough that a ray stops soon after its surface, long enough that the per-segment indexing stays small
against the density it saves (16 and 64 were slower or level: BENCHMARKS.md, "Rendering: the forward-only
path")."""


@dataclasses.dataclass
class GridScheduleConfig:
    """Coarse-to-fine resolution schedule (TensoRF's N_voxel list, HexPlane's time grid)."""

    init_voxels: int = 128**3
    """Voxel count of the initial grid (the per-axis resolution follows the box's aspect ratio)."""
    final_voxels: int = 300**3
    """Voxel count after the last upsampling (log-spaced in between, as TensoRF and HexPlane)."""
    upsample_steps: tuple[int, ...] = (2000, 3000, 4000, 5500, 7000)
    """Steps at which the grid is upsampled."""
    time_init: int = 16
    """Initial time resolution of the spatio-temporal planes (dynamic scenes)."""
    time_final: int = 24
    """Final time resolution (HexPlane D-NeRF: 16 -> 24, about a quarter to a half of the frame count)."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """The schedule is log-spaced between the sizes: each must be a positive count, the final sizes at least the
        initial ones (the schedule only upsamples), and the steps increasing (the i-th step gets the i-th size of
        the schedule: unsorted steps would grow the grid to its final size and then shrink it, and a repeated step
        would drop a size)."""
        for name in ("init_voxels", "final_voxels", "time_init", "time_final"):
            yield from at_least(name, getattr(self, name), 1)
        for init, final in (("init_voxels", "final_voxels"), ("time_init", "time_final")):
            if getattr(self, final) < getattr(self, init):
                yield final, (f"must be >= {init} ({getattr(self, init)}; the schedule only upsamples), got "
                              f"{getattr(self, final)}")
        steps = ' '.join(map(str, self.upsample_steps))
        if min(self.upsample_steps, default=0) < 0:
            yield "upsample_steps", f"must be steps >= 0, got {steps}"
        elif any(b <= a for a, b in zip(self.upsample_steps, self.upsample_steps[1:])):
            yield "upsample_steps", f"must be increasing steps, got {steps}"


@dataclasses.dataclass
class OccupancyConfig:
    """Occupancy (alpha-mask / emptiness) grid."""

    update_steps: tuple[int, ...] = (2000, 4000)
    """Steps at which the grid is recomputed (TensoRF: alpha masks; HexPlane: emptiness voxels)."""
    max_reso: int = 256
    """Per-axis cap of the occupancy resolution (it follows the model grid below that)."""
    threshold: float = 1e-4
    """Opacity above which a voxel counts as occupied (TensoRF alpha_mask_thre)."""
    num_times: int = 8
    """Dynamic scenes: the density is maximised over this many evenly spaced times; 0 = at every node of the
    current time grid. The density is piecewise linear in time between those nodes (the spatio-temporal planes
    are interpolated linearly in t, and the activation is monotone), so its maximum over all times lies on a node
    and 0 culls nothing that is occupied at any time; a fixed count can cull content that moves between the
    sampled times."""
    shrink_box: bool = True
    """At the first update, shrink the scene box to the occupied voxels (TensoRF does; not for NDC scenes)."""

    def problems(self) -> Iterator[tuple[str, str]]:
        if self.num_times < 0:
            yield "num_times", f"must be >= 0 (0 = every node of the time grid), got {self.num_times}"


@dataclasses.dataclass
class RadianceModelConfig(ModelConfig):
    """Grid radiance model: sampler, occupancy grid, field and volume renderer."""

    field: FieldConfig = dataclasses.field(default_factory=PlaneFieldConfig)
    """The radiance field (its ``planes`` field picks the plane parameterisation)."""
    grid: GridScheduleConfig = dataclasses.field(default_factory=GridScheduleConfig)
    """Coarse-to-fine grid schedule."""
    occupancy: OccupancyConfig = dataclasses.field(default_factory=OccupancyConfig)
    """Empty-space skipping."""
    step_ratio: float = 0.5
    """Sampling step in voxels (TensoRF: 0.5)."""
    max_samples: int = 1_000_000
    """Cap on samples per ray (TensoRF's nSamples); the count otherwise covers the box diagonal."""
    ndc_samples: int = 0
    """Samples per ray in NDC scenes; 0 = follow the grid rule (diagonal / step), as HexPlane and TensoRF."""
    distance_scale: float = 25.0
    """Optical depth is sigma * delta * distance_scale (TensoRF / HexPlane: 25)."""
    weight_threshold: float = 1e-4
    """Colour is evaluated only at samples whose weight exceeds this."""
    render_early_stop: Literal["auto", "on", "off"] = "auto"
    """Without gradients (evaluation, rendering, the viewer), evaluate the density in segments along each ray and
    stop a ray once its transmittance is below ``weight_threshold``: no later sample could reach that weight, so its
    colour would not be evaluated anyway. The colour is the full march's where there is no background (to float
    rounding: the density is evaluated in other batches, and vectorised kernels round a value by its position) and
    within ``weight_threshold`` of it where there is; the accumulation and depth lose at most that share. Training
    is never affected. ``auto``: on for rays without a background to composite (captures without alpha, where
    every ray ends on a surface: 53-62 % fewer density evaluations and faster renders on the kitchen video), off
    for rays with one (object captures with alpha, where most rays cross empty space and the segmented march cost
    more than it saved on toys and twister; BENCHMARKS.md, "Rendering: the forward-only path"). ``off``: evaluate
    the density at every sample (the upstream codes' behaviour)."""
    occlusion_weight: float = 0.0
    """Weight of the occlusion loss (FreeNeRF, Yang et al. 2023, sec. 3.2): the density of the samples in the first
    ``occlusion_fraction`` of each ray's sampled interval, summed per ray and divided by the ray's sample count,
    averaged over the rays. It is aimed at captures with few distinct viewpoints, where each training view can be
    explained by its own floaters just in front of the near plane, which the other views never see; 0 = off
    (neither HexPlane nor DaReNeRF has it)."""
    occlusion_fraction: float = 0.1
    """Share of each ray's sampled interval, from its start, that the occlusion loss covers (FreeNeRF: the first 10
    of 128 samples)."""
    occlusion_warmup: float = 0.0
    """Share of the run over which the occlusion loss's covered share falls linearly from
    ``occlusion_fraction_start`` to ``occlusion_fraction``, so that the scene is built from the back of the box
    forward: a surface that forms too far is nearly right in disparity and comes forward as the range recedes
    (density in front of a surface is a local move for gradient descent), while one that forms too near, as a
    small rig's periodic wall can, explains the training views and stays. 0.2 from 0.9 took every kitchen run to
    its far wall (+2-3 dB for both methods) and lowered both on studio by up to 1 dB, so no preset sets it
    (BENCHMARKS.md, "Video rigs: the wall's two depths"). 0 = the fixed ``occlusion_fraction`` from the first step
    (FreeNeRF); it needs ``occlusion_weight`` > 0."""
    occlusion_fraction_start: float = 0.9
    """The occlusion loss's covered share of each ray at step 0 when ``occlusion_warmup`` > 0."""
    distortion_weight: float = 0.0
    """Weight of mip-NeRF 360's distortion loss (Barron et al. 2022, sec. 3), on each ray's sampled interval
    normalised to [0, 1], averaged over the rays: it penalises a ray whose weight is split between a floater and
    the surface behind it, anywhere along the ray (the occlusion loss covers only the interval's start). K-Planes
    uses 0.001 on DyNeRF's videos; 0 = off (neither HexPlane nor DaReNeRF has it)."""

    view_warmup: float = 0.0
    """Share of the run over which the view direction reaches the colour MLP gradually: it is scaled by
    min(1, step / (view_warmup * (max_steps - 1))), full at the last step at most (the direction a saved model
    renders with), so the colour starts view-independent and the geometry has to explain the training views
    before view-dependent colour can (NeRF++'s shape-radiance ambiguity, Zhang et al. 2020, sec. 3: a colour free
    to vary with the direction fits a few views with wrong geometry); 0 = the full view direction
    from the first step (HexPlane, DaReNeRF). On a wide 5-camera video rig 1.0 recovered part of the sparse-rig
    trap and 0.2 did not; on a 7-camera one 1.0 set the trap (BENCHMARKS.md, "The sparse-rig trap: more suspects,
    and when it is set")."""

    def problems(self) -> Iterator[tuple[str, str]]:
        # a zero step or sample cap gives rays without samples (or infinitely many); a zero distance scale makes
        # every sample transparent; a weight threshold of 1 or more evaluates the colour nowhere
        if self.step_ratio <= 0:
            yield "step_ratio", f"must be > 0 (voxels per sample step), got {self.step_ratio}"
        yield from at_least("max_samples", self.max_samples, 1)
        yield from at_least("ndc_samples", self.ndc_samples, 0)
        if self.distance_scale <= 0:
            yield "distance_scale", f"must be > 0, got {self.distance_scale}"
        if not 0 <= self.weight_threshold < 1:
            yield "weight_threshold", f"must be in [0, 1), got {self.weight_threshold}"
        if self.occlusion_weight < 0:
            yield "occlusion_weight", f"must be >= 0, got {self.occlusion_weight}"
        if not 0 < self.occlusion_fraction <= 1:
            yield "occlusion_fraction", f"must be in (0, 1], got {self.occlusion_fraction}"
        if not 0 <= self.occlusion_warmup <= 1:
            yield "occlusion_warmup", f"must be in [0, 1] (a share of the run), got {self.occlusion_warmup}"
        if not 0 < self.occlusion_fraction_start <= 1:
            yield "occlusion_fraction_start", f"must be in (0, 1], got {self.occlusion_fraction_start}"
        if self.occlusion_warmup > 0 and self.occlusion_weight <= 0:
            yield "occlusion_warmup", "needs occlusion-weight > 0 (the occlusion loss it warms up is off)"
        if self.distortion_weight < 0:
            yield "distortion_weight", f"must be >= 0, got {self.distortion_weight}"
        if not 0 <= self.view_warmup <= 1:
            yield "view_warmup", f"must be in [0, 1] (a share of the run), got {self.view_warmup}"


def voxels_to_reso(n_voxels: int, box: Tensor) -> tuple[int, int, int]:
    """Per-axis resolution with cubic voxels and ``n_voxels`` in total (TensoRF's N_to_reso)."""
    size = box[1] - box[0]
    voxel = (size.prod() / n_voxels) ** (1.0 / 3.0)
    return tuple(int(v) for v in (size / voxel).long().clamp(min=2).tolist())  # type: ignore[return-value]


def log_schedule(start: int, end: int, n: int) -> list[int]:
    """n values log-spaced from start (exclusive) to end (inclusive), rounded (TensoRF's N_voxel_list)."""
    if n == 0:
        return []
    vals = torch.exp(torch.linspace(math.log(start), math.log(end), n + 1)).round().long()[1:]
    return [int(v) for v in vals]


@builds(RadianceModelConfig)
class RadianceModel(Model):
    config: RadianceModelConfig

    def __init__(self, config: RadianceModelConfig, context: ModelContext):
        super().__init__(config, context)
        box = torch.tensor(context.scene_box, dtype=torch.float32)
        if not bool((box[1] > box[0]).all()):
            raise ValueError(f"scene box {context.scene_box} is empty")
        self.register_buffer("aabb", box)
        reso = voxels_to_reso(config.grid.init_voxels, box)
        fctx = FieldContext(dynamic=context.dynamic, num_times=context.num_times, grid_reso=reso,
                            time_reso=config.grid.time_init)
        self.field: Field = config.field.setup(context=fctx)
        self.occupancy = OccupancyGrid()
        self.register_buffer("reso", torch.tensor(reso, dtype=torch.long))
        g = config.grid
        self._voxel_schedule = dict(zip(g.upsample_steps, log_schedule(g.init_voxels, g.final_voxels, len(g.upsample_steps))))
        self._time_schedule = dict(zip(g.upsample_steps, log_schedule(g.time_init, g.time_final, len(g.upsample_steps))))
        self._jitter_gen: torch.Generator | None = None
        self._notes: list[dict[str, str]] = []
        self._view_scale = 1.0  # set per step by before_step; a loaded model renders with the full direction
        # the occlusion loss's share during its warm-up, set per step by before_step; None = the config's share (a
        # loaded model, a model not driven by the trainer)
        self._occlusion_fraction: float | None = None

    # ----------------------------------------------------------------------------------------------- schedule
    def set_generator(self, gen: torch.Generator) -> None:
        """The generator that draws sample jitter, on the model's device (the trainer checkpoints its state)."""
        self._jitter_gen = gen

    def current_voxels(self, step: int) -> int:
        n = self.config.grid.init_voxels
        for s, v in self._voxel_schedule.items():
            if step >= s:
                n = v
        return n

    def current_time_reso(self, step: int) -> int:
        t = self.config.grid.time_init
        for s, v in self._time_schedule.items():
            if step >= s:
                t = v
        return t

    def before_step(self, step: int) -> list[str]:
        events: list[str] = []
        self._view_scale = self.view_scale(step)
        self._occlusion_fraction = self.occlusion_fraction(step)
        occ = self.config.occupancy
        if step in occ.update_steps:
            events += self.update_occupancy(shrink=occ.shrink_box and not self.context.ndc and not self.occupancy.active,
                                            step=step)
        if step in self._voxel_schedule:
            reso = voxels_to_reso(self._voxel_schedule[step], self.aabb)
            if self.field.resample(reso, self._time_schedule[step]):
                events.append("params")
            self.reso.copy_(torch.tensor(reso))
            events.append(f"upsample to {reso} x T={self._time_schedule[step]}")
        return events

    def view_scale(self, step: int) -> float:
        """The factor on the colour MLP's view direction at ``step`` (:attr:`RadianceModelConfig.view_warmup`)."""
        span = self.config.view_warmup * (self.context.max_steps - 1)
        return 1.0 if span <= 0 else min(1.0, step / span)

    def occlusion_fraction(self, step: int) -> float:
        """The occlusion loss's covered share of each ray at ``step`` (:attr:`RadianceModelConfig.occlusion_warmup`)."""
        c = self.config
        span = c.occlusion_warmup * (self.context.max_steps - 1)
        if span <= 0 or step >= span:
            return c.occlusion_fraction
        return c.occlusion_fraction_start + (c.occlusion_fraction - c.occlusion_fraction_start) * step / span

    def samples_per_ray(self) -> int | None:
        return self._step_and_samples()[1]

    def _step_and_samples(self) -> tuple[float, int]:
        box = self.aabb[1] - self.aabb[0]
        if self.context.ndc and self.config.ndc_samples > 0:
            n = self.config.ndc_samples
            return (self.context.far - self.context.near) / n, n
        step, n = samples_for_box(box, self.reso, self.config.step_ratio, self.config.max_samples)
        if self.context.ndc:  # NDC: n samples spread evenly over t in [near, far] (TensoRF sample_ray_ndc)
            return (self.context.far - self.context.near) / n, n
        return step, n

    def occupancy_times(self) -> Tensor:
        """The times in [-1, 1] the occupancy grid maximises the density over (see OccupancyConfig.num_times)."""
        n = self.config.occupancy.num_times
        if n == 0:
            n = self.field.time_knots()
        return torch.linspace(-1, 1, max(n, 1))

    @torch.no_grad()
    def update_occupancy(self, shrink: bool, step: int) -> list[str]:
        state = self.field.prepare()
        reso = tuple(min(int(r), self.config.occupancy.max_reso) for r in self.reso.tolist())
        times = self.occupancy_times() if self.context.dynamic else None
        # opacity over one sampling step, as the renderer will see it (in NDC the step is in t units)
        world_step, _ = self._step_and_samples()
        ok = self.occupancy.update(lambda x, t: self.field.density(state, x, t), reso, world_step,
                                   self.config.distance_scale, self.config.occupancy.threshold,
                                   None if times is None else times.to(self.aabb.device))
        if not ok:
            return ["occupancy update skipped: no occupied voxel (kept the previous grid)"]
        self.field.on_occupancy_update(int(self.occupancy.updates))
        events = [f"occupancy grid {reso}: {float(self.occupancy.grid.float().mean()):.1%} occupied"]
        if shrink:
            bounds = self.occupancy.occupied_bounds()
            assert bounds is not None
            # pad by one occupancy voxel so the dilated surface stays inside
            vox = 2.0 / (torch.tensor(reso, device=bounds.device, dtype=torch.float32) - 1)
            crop = torch.stack([(bounds[0] - vox).clamp(min=-1), (bounds[1] + vox).clamp(max=1)])
            size = self.aabb[1] - self.aabb[0]
            new_box = torch.stack([self.aabb[0] + (crop[0] + 1) / 2 * size, self.aabb[0] + (crop[1] + 1) / 2 * size])
            reso_new = voxels_to_reso(self.current_voxels(step), new_box)
            if self.field.resample(reso_new, self.current_time_reso(step), crop=crop):
                events.append("params")
            self.aabb.copy_(new_box)
            self.reso.copy_(torch.tensor(reso_new))
            # the occupancy grid was computed over the old box: re-express it over the new one
            self.occupancy.grid = _crop_grid(self.occupancy.grid, crop)
            events.append(f"scene box shrunk to {[round(v, 3) for v in new_box.flatten().tolist()]}")
        return events

    # ----------------------------------------------------------------------------------------------- render
    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        return self.field.param_groups()

    def _normalize(self, pts: Tensor) -> Tensor:
        return (pts - self.aabb[0]) / (self.aabb[1] - self.aabb[0]) * 2 - 1

    def prepare_passes(self) -> tuple[Any, list[tuple[Tensor, Tensor]]] | None:
        return self.field.detach_state(self.field.prepare())

    def render_state(self) -> Any:
        # decoded once per render; the field keeps its stacked plane tables in it across the chunks
        return self.field.prepare()

    def forward(self, batch: RayBatch, jitter: bool = True, state: Any = None) -> dict[str, Tensor]:
        if state is None:
            state = self.field.prepare()
        o, d = batch.origins, batch.dirs
        dnorm = torch.linalg.norm(d, dim=-1)
        viewdirs = d / dnorm.clamp(min=1e-12)[:, None]
        if self._view_scale != 1.0:  # once per ray, before the directions are repeated for every coloured sample
            viewdirs = viewdirs * self._view_scale
        t_min, t_max, hit = ray_box_intersect(o, d, self.aabb, self.context.near, self.context.far)
        step, n_samples = self._step_and_samples()
        u = torch.rand(len(batch), generator=self._jitter_gen, device=o.device) if jitter else None
        z, deltas, valid = stratified_samples(t_min, t_max, step, n_samples, u)
        # only as many sample slots as the longest ray needs (saves work when the box is small)
        n_used = int(valid.sum(-1).max()) if valid.numel() else 0
        z, deltas, valid = z[:, :n_used], deltas[:, :n_used], valid[:, :n_used]
        pts = o[:, None, :] + z[..., None] * d[:, None, :]
        xn = self._normalize(pts)
        early_stop = self.early_stop(batch) and not torch.is_grad_enabled()
        if self.occupancy.active:
            valid = self.occupancy.query(xn, valid)
        times = None
        if self.context.dynamic and batch.times is not None:
            times = (batch.times * 2 - 1)[:, None].expand(-1, n_used)

        tau_scale = deltas * dnorm[:, None] * self.config.distance_scale
        if early_stop:
            sigma, valid = self._density_early_stop(state, xn, valid, times, tau_scale)
        else:
            sigma = self._density_at(state, xn, valid, times, torch.zeros_like(z))
        weights, _ = render_weights(sigma, tau_scale)
        app = weights > self.config.weight_threshold
        rgb = torch.zeros(*z.shape, 3, device=z.device, dtype=z.dtype)
        if bool(app.any()):
            ta = times[app][:, None] if times is not None else None
            dirs = viewdirs[:, None, :].expand(-1, n_used, -1)[app]
            rgb = rgb.masked_scatter(app[..., None], self.field.color(state, xn[app], ta, dirs).to(rgb.dtype))
        color, acc, depth = composite(weights, rgb, z, batch.background)
        out = {"rgb": color, "accumulation": acc, "depth": depth, "_state": state,  # type: ignore[dict-item]
               "num_samples": valid.sum()}
        if self.config.occlusion_weight > 0:
            share = self.config.occlusion_fraction if self._occlusion_fraction is None else self._occlusion_fraction
            front = t_min + share * (t_max - t_min).clamp(min=0)
            in_front = valid & (z < front[:, None])
            # per ray: the front samples' density over the ray's sample count (FreeNeRF's (1/K) sum_k m_k sigma_k)
            out["_occlusion"] = (sigma * in_front).sum(-1) / max(n_samples, 1)
        if self.config.distortion_weight > 0 and torch.is_grad_enabled():
            out["_distortion"] = distortion_loss(weights, z, deltas, t_min, t_max)
        return out

    def early_stop(self, batch: RayBatch) -> bool:
        """Whether a render of ``batch`` stops its rays early (:attr:`RadianceModelConfig.render_early_stop`)."""
        mode = self.config.render_early_stop
        return mode == "on" or (mode == "auto" and batch.background is None)

    def _density_at(self, state: Any, xn: Tensor, mask: Tensor, times: Tensor | None, out: Tensor) -> Tensor:
        """``out`` with the density written at the ``mask``ed samples."""
        if not bool(mask.any()):
            return out
        tv = times[mask][:, None] if times is not None else None
        # .to(): under autocast the field returns float16 / bfloat16; masked_scatter needs equal dtypes, and the
        # weights and compositing stay in the rays' precision
        return out.masked_scatter(mask, self.field.density(state, xn[mask], tv).to(out.dtype))

    def _density_early_stop(self, state: Any, xn: Tensor, valid: Tensor, times: Tensor | None,
                            tau_scale: Tensor) -> tuple[Tensor, Tensor]:
        """The density march of :attr:`RadianceModelConfig.render_early_stop`. Each ray's valid samples (in the box
        and in occupied voxels) are first packed to the left of an (R, K) array, in order; segment k then evaluates
        columns [k G, (k + 1) G) (G = :data:`EARLY_STOP_SEGMENT`) for the rays whose optical depth so far leaves a
        transmittance of at least ``weight_threshold``. Packing keeps every segment about G real evaluations per
        ray, so the march costs little where there is little to save (object scenes, where most sample slots are
        empty space). Returns the density (0 past each ray's stop) and the samples evaluated.

        Every sample past the stop has T_i < threshold, so w_i = T_i alpha_i < threshold as well, and the colour
        step (``weights > weight_threshold``) would skip it anyway. The stop is taken with a margin of 1e-3 in
        optical depth, far above the float32 difference between this running sum and the renderer's cumsum, so
        that no sample the full march would colour is dropped (tests/engine/test_render_early_stop.py)."""
        counts = valid.sum(-1)
        k = int(counts.max()) if counts.numel() else 0
        if k == 0:
            return torch.zeros_like(tau_scale), valid
        packed = torch.arange(k, device=valid.device)[None, :] < counts[:, None]  # (R, K), ray-major like valid
        slot = torch.zeros(packed.shape, dtype=torch.long, device=valid.device)
        slot[packed] = valid.nonzero()[:, 1]  # the sample slot each packed entry comes from (0 for padding)
        pts = xn.gather(1, slot[..., None].expand(-1, -1, xn.shape[-1]))
        tau = tau_scale.gather(1, slot)
        tp = times.gather(1, slot) if times is not None else None
        sig = torch.zeros_like(tau)
        done = torch.zeros_like(packed)
        limit = -math.log(self.config.weight_threshold) + 1e-3
        depth = tau.new_zeros(tau.shape[0])
        for lo in range(0, k, EARLY_STOP_SEGMENT):
            alive = depth < limit
            if not bool(alive.any()):
                break
            seg = slice(lo, lo + EARLY_STOP_SEGMENT)
            mask = packed[:, seg] & alive[:, None]
            if not bool(mask.any()):
                continue
            tv = tp[:, seg][mask][:, None] if tp is not None else None
            # .to(): under autocast the field returns float16 / bfloat16; the weights stay in the rays' precision
            part = torch.zeros_like(sig[:, seg]).masked_scatter(
                mask, self.field.density(state, pts[:, seg][mask], tv).to(sig.dtype))
            sig[:, seg] = part
            done[:, seg] = mask
            depth = depth + (part * tau[:, seg]).sum(-1)
        sigma = torch.zeros_like(tau_scale).masked_scatter(valid, sig[packed])
        return sigma, valid.masked_scatter(valid, done[packed])

    def losses(self, outputs: dict[str, Tensor], batch: RayBatch, lr_scale: float) -> dict[str, Loss]:
        assert batch.rgb is not None
        out = {"mse": ray_mean(F.mse_loss(outputs["rgb"], batch.rgb))}
        if "_occlusion" in outputs:
            out["occlusion"] = ray_mean(self.config.occlusion_weight * outputs["_occlusion"].mean())
        if "_distortion" in outputs:
            out["distortion"] = ray_mean(self.config.distortion_weight * outputs["_distortion"].mean())
        # the field's regularisers depend on its parameters only, not on the rays
        out.update({k: per_step(v) for k, v in self.field.losses(outputs["_state"], lr_scale).items()})
        return out

    def train_metrics(self, losses: dict[str, float]) -> dict[str, float]:
        mse = losses["mse"]
        return {"mse": mse, "train_psnr": -10 * math.log10(max(mse, 1e-12))}

    def components(self) -> list[tuple[str, str, str]]:
        occ = self.config.occupancy
        g = self.config.grid
        out = self.field.components()
        out += [("ray sampler", f"stratified, step {self.config.step_ratio} voxel, per-ray jitter",
                "NDC: t in [0, 1]" if self.context.ndc else "clipped to the scene box")]
        if occ.update_steps:
            out.append(("occupancy grid", f"updates at {list(occ.update_steps)}",
                        "box shrink at the first" if occ.shrink_box and not self.context.ndc else "no box shrink"))
        mode = self.config.render_early_stop
        if mode != "off":
            when = "for rays without a background (auto)" if mode == "auto" else "for every ray (on)"
            out.append(("render early stop", f"rays stop at transmittance < {self.config.weight_threshold:g} {when}",
                        "evaluation and rendering only: no later sample could reach the colour threshold"))
        if self.config.occlusion_weight > 0:
            out.append(("occlusion loss", f"weight {self.config.occlusion_weight:g} on the first "
                                          f"{self.config.occlusion_fraction:.0%} of each ray"
                                          + (f" (from {self.config.occlusion_fraction_start:.0%} over the first "
                                             f"{self.config.occlusion_warmup:.0%} of the steps)"
                                             if self.config.occlusion_warmup > 0 else ""),
                        "density in front of the cameras penalised (FreeNeRF)"))
        if self.config.distortion_weight > 0:
            out.append(("distortion loss", f"weight {self.config.distortion_weight:g}",
                        "rays' weight split along the ray penalised (mip-NeRF 360)"))
        if self.config.view_warmup > 0:
            out.append(("view warm-up", f"view direction ramped in over the first {self.config.view_warmup:.0%} "
                                        "of the steps", "colour view-independent at the start"))
        if g.upsample_steps:
            sched = log_schedule(g.init_voxels, g.final_voxels, len(g.upsample_steps))
            t = f", time {g.time_init} -> {g.time_final}" if self.context.dynamic else ""
            out.append(("grid schedule", f"{round(g.init_voxels ** (1 / 3))}^3 -> {round(sched[-1] ** (1 / 3))}^3{t}",
                        f"upsampling at {list(g.upsample_steps)}"))
        return out

    def stats(self) -> dict[str, float]:
        step, n = self._step_and_samples()
        out = {"samples_per_ray": float(n), "reso": float(self.reso.prod()) ** (1 / 3)}
        out.update(self.field.stats())
        return out


def _crop_grid(grid: Tensor, crop: Tensor) -> Tensor:
    """Resample a boolean (X, Y, Z) grid to the sub-box ``crop`` ((2, 3) normalised), keeping its resolution."""
    res = grid.shape
    axes = [torch.linspace(float(crop[0, i]), float(crop[1, i]), res[i], device=grid.device) for i in range(3)]
    pts = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)
    idx = ((pts + 1) * 0.5 * (torch.tensor(res, device=grid.device) - 1)).round().long()
    for i in range(3):
        idx[..., i] = idx[..., i].clamp(0, res[i] - 1)
    # dilate by one voxel so that nearest-neighbour resampling cannot open holes
    g = F.max_pool3d(grid.float()[None, None], kernel_size=3, padding=1, stride=1)[0, 0] > 0
    return g[idx[..., 0], idx[..., 1], idx[..., 2]]
