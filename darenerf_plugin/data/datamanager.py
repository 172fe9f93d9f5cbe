"""The datamanager: random ray batches over all training pixels (and times), and full test images.

Images stay uint8; each batch gathers R pixels, converts only those to float and generates their rays on the fly
(no per-pixel ray or float image cache, so memory is the uint8 images plus, optionally, one int64 index per
pixel whose ray hits the scene box).
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Annotated, Literal

import numpy as np
import torch
import tyro
from torch import Tensor

from darenerf_plugin.configs.base import InstantiateConfig, builds
from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.dataparser import DataparserOutputs
from darenerf_plugin.data.images import SubsetSource
from darenerf_plugin.data.samplers import PixelSamplerConfig, SamplerContext, UniformPixelSamplerConfig, sampler_choices
from darenerf_plugin.errors import ConfigError, DataError, RunWarning
from darenerf_plugin.kernels.rays import ndc_rays, pixel_rays, ray_box_intersect

Background = Literal["auto", "white", "black", "random", "none"]


@dataclasses.dataclass
class DataManagerConfig(InstantiateConfig):
    """Ray batches from a dataparser's splits."""

    batch_size: int = 4096
    """Rays per training step (TensoRF / HexPlane / supplementary E: 4096)."""
    sampler: Annotated[PixelSamplerConfig, tyro.conf.arg(constructor_factory=sampler_choices)] = dataclasses.field(
        default_factory=UniformPixelSamplerConfig)
    """Which pixels each batch draws: uniform, or ISG/IST importance sampling for video (the video presets'
    choice). On the command line a subcommand, ``datamanager.sampler:uniform`` or
    ``datamanager.sampler:hierarchical``; its flags (``--datamanager.sampler.ist-alpha 0.1``) select the preset's
    own type without it."""
    background: Background = "auto"
    """Background colour composited behind the rendering: auto = white when the images carry alpha (NeRF-synthetic,
    D-NeRF, as the papers do) and none otherwise; random = a random colour per ray while training."""
    ndc: Literal["auto", "on", "off"] = "auto"
    """Normalised device coordinates: auto = on for forward-facing captures seen from at least ndc_min_cameras
    distinct camera positions; world-space rays otherwise."""
    ndc_min_cameras: int = 10
    """With ndc auto: the fewest distinct training camera positions for which a forward-facing capture gets NDC
    rays. NDC gives every depth the same footprint in pixels, so with few cameras each view can be explained by its
    own floaters in front of the scene, which the others never see; a world-space frustum box makes that region
    coarse. Measured (BENCHMARKS.md, "NDC and camera count"): on the shelf scene NDC loses to world space with 5
    and 7 training views (14.9 vs 22.1 dB, 19.3 vs 22.9 dB) and wins with 10 and 21 (25.7 vs 22.7, 28.6 vs 24.5);
    on the 5-camera kitchen video NDC stalls at 17 dB where world space reaches 27.8 dB."""
    filter_rays_outside_box: bool = True
    """Never draw pixels whose rays miss the scene box (TensoRF / HexPlane filter them at start; not in NDC)."""
    filter_max_pixels: int = 200_000_000
    """Skip that filtering above this many training pixels (it keeps one int64 per pixel)."""
    train_fraction: float = 1.0
    """Fraction of the training images kept (a fixed random subset; supplementary table S9 uses 0.75 and 0.5)."""
    train_fraction_seed: int = 0
    """Seed of that subset."""
    images_on_device: Literal["auto", "on", "off"] = "auto"
    """Keep the training images on the training device as uint8 and gather each batch's pixels there (no host
    gather and copy per step): auto = on CUDA when they take at most half of the free GPU memory; on = always (also
    on CPU, where it gathers from one torch tensor instead of the image source); off = gather on the host."""
    prefetch: Literal["auto", "on", "off"] = "auto"
    """Draw the next step's batch (pixel indices, the host gather of their colours, copied to pinned memory on
    CUDA) on a worker thread while the current step trains, and copy it to the device without blocking: auto = on
    CUDA when the images stay in host memory (too large for the GPU); on = always (also on CPU, where the worker
    competes with the step for the cores); off = draw each batch when its step starts. The batches are the same
    either way (tested bit-identical, resume included)."""


@dataclasses.dataclass(frozen=True)
class HostBatch:
    """A training batch as drawn on the host (:meth:`DataManager.draw`), before its rays are made on the device.

    Attributes:
        flat: flat pixel indices (R,) int64 ``image * H * W + row * W + col``.
        img, rows, cols: the same pixels as (image, row, column) indices (R,) int64.
        px: their uint8 colours (R, C) gathered on the host (pinned on CUDA), or None when the images are held
            on the device.
        background: per-ray background colours (R, 3), or None.
    """

    flat: Tensor
    img: Tensor
    rows: Tensor
    cols: Tensor
    px: Tensor | None
    background: Tensor | None


@dataclasses.dataclass(frozen=True)
class RayPlan:
    """How rays are made for this scene, decided from the data (see :func:`plan_rays`)."""

    ndc: bool
    background: Literal["white", "black", "random"] | None
    box: tuple[tuple[float, float, float], tuple[float, float, float]]
    near: float
    far: float
    notes: tuple[tuple[str, str, str], ...]


def distinct_camera_positions(c2w: Tensor, rel_tol: float = 1e-4) -> int:
    """How many distinct camera centres ``c2w`` (N, 3, 4) holds (the frames of one video camera share one).

    Centres are compared on a grid of ``rel_tol`` times the rig's extent (the largest distance from their mean), so
    repeated poses and float noise count once; distinct viewpoints are many grid cells apart.
    """
    centres = c2w[:, :3, 3].double()
    if len(centres) == 0:
        return 0
    extent = float((centres - centres.mean(0)).norm(dim=-1).max())
    if extent == 0.0:
        return 1
    return len(torch.unique(torch.round(centres / (extent * rel_tol)), dim=0))


def plan_rays(config: DataManagerConfig, train: DataparserOutputs) -> RayPlan:
    """Decide NDC and background compositing from the scene's properties (the data decides; flags can force)."""
    notes = []
    n_train = len(train.cameras.c2w)
    views = distinct_camera_positions(train.cameras.c2w)
    if n_train > 1 and views == 1:
        # a panorama or a tripod video: every ray of a scene point starts at the same centre, so nothing fixes its
        # depth and the planes can fit the images at any depth; the run trains, but novel views will not hold
        warnings.warn(f"all {n_train} training cameras of {train.family} data sit at one position: no parallax, "
                      "so the scene's depth is not constrained and views away from that position will be wrong",
                      RunWarning, stacklevel=2)
        notes.append(("parallax", "none", f"all {n_train} training cameras at one position"))
    if config.ndc_min_cameras < 0:
        raise ConfigError(f"--datamanager.ndc-min-cameras must be >= 0, got {config.ndc_min_cameras}")
    if config.ndc == "auto":
        if not train.forward_facing:
            ndc = False
            notes.append(("rays", "world space", "not a forward-facing capture"))
        else:
            ndc = views >= config.ndc_min_cameras
            notes.append(("rays", "NDC", f"forward-facing capture, {views} camera positions") if ndc else
                         ("rays", "world space", f"forward-facing but only {views} distinct camera position(s) "
                                                 f"(< ndc_min_cameras {config.ndc_min_cameras}): NDC would let "
                                                 "each view fit its own near-plane floaters"))
    else:
        ndc = config.ndc == "on"
        notes.append(("rays", "NDC" if ndc else "world space", f"forced by --datamanager.ndc {config.ndc}"))
    if ndc and (train.ndc_focal is None or train.ndc_box is None):
        raise ConfigError(f"NDC rays need a forward-facing capture; the {train.family} parser gives no NDC focal/box")
    if config.background == "auto":
        bg = "white" if train.has_alpha else None
        notes.append(("background", "white", "images carry alpha") if bg
                     else ("background", "none", "images have no alpha"))
    elif config.background == "none":
        bg = None
        notes.append(("background", "none", "forced"))
    else:
        bg = config.background
        notes.append(("background", bg, "forced" + ("" if train.has_alpha else "; the images have no alpha")))
    if ndc:
        assert train.ndc_box is not None
        box = train.ndc_box.tolist()
        near, far = 0.0, 1.0
    else:
        box = train.scene_box.tolist()
        near, far = train.near, train.far
    return RayPlan(ndc=ndc, background=bg, box=(tuple(box[0]), tuple(box[1])), near=near, far=far, notes=tuple(notes))


def make_rays(data: DataparserOutputs, plan: RayPlan, img: Tensor, rows: Tensor, cols: Tensor,
              device: torch.device, cameras: Cameras | None = None) -> tuple[Tensor, Tensor, Tensor | None]:
    """Origins, directions and times of the rays through pixels (img, rows, cols) of ``data``'s cameras, or of
    ``cameras`` (a render path's) in ``data``'s ray space (its NDC focal and image size)."""
    cams = data.cameras if cameras is None else cameras
    dist = cams.distortion[img] if cams.distortion is not None else None
    fisheye = cams.fisheye[img] if cams.fisheye is not None else None
    o, d = pixel_rays(cams.c2w[img], cams.fx[img], cams.fy[img], cams.cx[img], cams.cy[img], cols, rows, dist,
                      fisheye)
    if plan.ndc:
        assert data.ndc_focal is not None
        h, w = data.images.hw
        o, d = ndc_rays(o, d, float(w), float(h), data.ndc_focal, near=1.0)
    times = cams.times[img] if cams.times is not None else None
    return o.to(device), d.to(device), (times.to(device) if times is not None else None)


@builds(DataManagerConfig)
class DataManager:
    """Training batches and evaluation images.

    Args:
        config: datamanager config.
        train: training split.
        test: evaluation split (or None).
        max_steps: run length (for staged samplers).
        device: where batches go.
        cache_dir: where samplers may cache derived data.
    """

    def __init__(self, config: DataManagerConfig, train: DataparserOutputs, test: DataparserOutputs | None,
                 max_steps: int, device: torch.device, cache_dir: str | None = None, training: bool = True):
        self.config = config
        self.device = device
        if not 0 < config.train_fraction <= 1:
            raise ConfigError(f"--datamanager.train-fraction must be in (0, 1], got {config.train_fraction}")
        if config.batch_size < 1:
            raise ConfigError(f"--datamanager.batch-size must be >= 1, got {config.batch_size}")
        self.notes: list[tuple[str, str, str]] = []
        if config.train_fraction < 1:
            train = _subset(train, config.train_fraction, config.train_fraction_seed)
            self.notes.append(("training images", f"{len(train.images)} kept", f"train_fraction {config.train_fraction}"))
        self.train = train
        self.test = test
        self.plan = plan_rays(config, train)
        self.notes.extend(self.plan.notes)
        self.sampler = None
        if training:  # evaluation and rendering draw no training batches
            candidates = self._candidates()
            self.sampler = config.sampler.setup(data=train, context=SamplerContext(max_steps, candidates, cache_dir))
            self.notes.append(("pixel sampler", self.sampler.describe(), self.sampler.reason()))
        self.generator = torch.Generator().manual_seed(0)
        self._resident: Tensor | None = None  # (N * H * W, C) uint8 training pixels on the device, when held there

    def prepare(self) -> None:
        """Precompute what the training sampler needs (importance weights), so it is not counted as training, and
        upload the training images to the device when they are to be held there."""
        if self.sampler is not None:
            self.sampler.prepare()
            self._upload_images()
            if self.prefetches():
                self.notes.append(("batch prefetch", "next batch drawn on a worker thread",
                                   f"--datamanager.prefetch {self.config.prefetch}"
                                   + ("; images in host memory: gathered there, copied from pinned memory"
                                      if self.device.type == "cuda" else "")))

    def _upload_images(self) -> None:
        images = self.train.images
        n, (h, w), c = len(images), images.hw, images.channels
        need = n * h * w * c
        want = self.config.images_on_device
        if want == "off" or (want == "auto" and self.device.type != "cuda"):
            return
        if want == "auto":
            free, _ = torch.cuda.mem_get_info(self.device)
            if need > free // 2:
                self.notes.append(("training images", "host memory",
                                   f"{need / 2**30:.1f} GiB uint8 > half the free GPU memory ({free / 2**30:.1f} GiB)"))
                return
        resident = torch.empty((n, h, w, c), dtype=torch.uint8, device=self.device)
        for i in range(n):  # one image at a time: host memory never holds more than one decoded copy
            resident[i].copy_(torch.from_numpy(np.ascontiguousarray(images.image(i))))
        self._resident = resident.view(n * h * w, c)
        self.notes.append(("training images", f"on {self.device.type} as uint8", f"{need / 2**30:.2f} GiB; batches "
                                                                                 "are gathered there"))

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def prefetches(self) -> bool:
        """Whether training batches are drawn ahead on a worker thread (``--datamanager.prefetch``)."""
        want = self.config.prefetch
        return want == "on" or (want == "auto" and self.device.type == "cuda" and self._resident is None)

    def _candidates(self) -> Tensor | None:
        """Flat indices of the training pixels batches may draw (None = all): inside the box and the masks."""
        box = self._box_candidates()
        masks = self.train.masks
        if masks is None:
            return box
        n, (h, w) = len(self.train.images), self.train.images.hw
        keep = np.concatenate([np.flatnonzero(masks.image(i)[..., 0].reshape(-1) >= 128) + i * h * w
                               for i in range(n)])
        if box is not None:
            keep = np.intersect1d(keep, box.numpy(), assume_unique=True)
        if len(keep) == 0:
            raise ConfigError("the masks leave no training pixel (mask_path images are all dark)")
        self.notes.append(("pixel masks", "masked pixels never drawn", f"{len(keep)} of {n * h * w} pixels kept"))
        return torch.from_numpy(keep.astype(np.int64))

    def _box_candidates(self) -> Tensor | None:
        n, (h, w) = len(self.train.images), self.train.images.hw
        if not self.config.filter_rays_outside_box or self.plan.ndc:
            return None
        if n * h * w > self.config.filter_max_pixels:
            self.notes.append(("ray filter", "off", f"{n * h * w} pixels > filter_max_pixels"))
            return None
        box = torch.tensor(self.plan.box)
        keep = []
        rows = torch.arange(h).repeat_interleave(w)
        cols = torch.arange(w).repeat(h)
        for i in range(n):
            img = torch.full((h * w,), i, dtype=torch.long)
            o, d, _ = make_rays(self.train, self.plan, img, rows, cols, torch.device("cpu"))
            _, _, hit = ray_box_intersect(o, d, box, self.plan.near, self.plan.far)
            keep.append(hit.nonzero()[:, 0] + i * h * w)
        cand = torch.cat(keep)
        if len(cand) == 0:
            corners = [[float(f"{v:.3g}") for v in row] for row in self.plan.box]
            raise DataError(*self.train.where("scene_box"), f"no training ray meets the scene box {corners} between "
                            f"near {self.plan.near:g} and far {self.plan.far:g}; check the box and near/far")
        self.notes.append(("ray filter", "rays that miss the box dropped", f"{len(cand)} of {n * h * w} training rays hit it"))
        return cand

    def _background(self, n: int, training: bool) -> Tensor | None:
        bg = self.plan.background
        if bg is None:
            return None
        if bg == "random" and training:
            return torch.rand(n, 3, generator=self.generator)
        value = 0.0 if bg == "black" else 1.0  # evaluation of a random-background run uses white, as HexPlane
        return torch.full((n, 3), value)

    def _targets(self, px: np.ndarray | Tensor, bg: Tensor | None) -> Tensor:
        if isinstance(px, np.ndarray):
            # a read-only view (a frame cache opened read-only) is copied: torch warns on non-writable arrays
            px = torch.from_numpy(px if px.flags.writeable else px.copy())
        x = px.float() / 255.0
        rgb = x[:, :3]
        if x.shape[1] == 4:
            a = x[:, 3:4]
            bg = bg.to(x.device) if bg is not None else torch.zeros_like(rgb)
            rgb = rgb * a + bg * (1 - a)
        return rgb

    def next_batch(self, step: int, n: int | None = None) -> RayBatch:
        """A training batch of ``n`` rays (default ``batch_size``; under torchrun each rank draws its share) for
        ``step``."""
        return self.to_device(self.draw(step, n))

    def draw(self, step: int, n: int | None = None) -> HostBatch:
        """The host half of ``next_batch``: the step's pixel indices, their colours gathered from the images
        (unless the images are held on the device) and the background. The only part that uses
        :attr:`generator`, so a worker thread can run it for the next step while this one trains."""
        if self.sampler is None:
            raise RuntimeError("this datamanager was built for evaluation (training=False)")
        flat = self.sampler.sample(self.config.batch_size if n is None else n, step, self.generator)
        h, w = self.train.images.hw
        img, rem = flat // (h * w), flat % (h * w)
        rows, cols = rem // w, rem % w
        px = None
        if self._resident is None:
            got = self.train.images.gather(img.numpy(), rows.numpy(), cols.numpy())
            # a read-only view (a frame cache opened read-only) is copied: torch warns on non-writable arrays
            px = torch.from_numpy(got if got.flags.writeable else got.copy())
            if self.device.type == "cuda":
                px = px.pin_memory()  # a non-blocking copy in to_device
        return HostBatch(flat, img, rows, cols, px, self._background(len(flat), training=True))

    def to_device(self, batch: HostBatch) -> RayBatch:
        """The device half of ``next_batch``: rays and target colours of a drawn batch on the training device."""
        if batch.px is None:  # the pixels are on the device: send the indices, not the pixels
            assert self._resident is not None
            px = self._resident[batch.flat.to(self.device, non_blocking=True)]
        else:
            px = batch.px.to(self.device, non_blocking=True)
        bg = batch.background
        o, d, t = make_rays(self.train, self.plan, batch.img, batch.rows, batch.cols, self.device)
        return RayBatch(o, d, t, self._targets(px, bg).to(self.device), None if bg is None else bg.to(self.device))

    def num_eval_images(self) -> int:
        return 0 if self.test is None else len(self.test.images)

    def eval_image(self, i: int, data: DataparserOutputs | None = None) -> tuple[RayBatch, Tensor]:
        """All rays of evaluation image ``i`` and its ground truth (H, W, 3) in [0, 1]."""
        data = data or self.test
        assert data is not None
        h, w = data.images.hw
        rows = torch.arange(h).repeat_interleave(w)
        cols = torch.arange(w).repeat(h)
        img = torch.full((h * w,), i, dtype=torch.long)
        bg = self._background(h * w, training=False)
        px = data.images.image(i).reshape(h * w, -1)
        gt = self._targets(np.ascontiguousarray(px), bg).view(h, w, 3)
        o, d, t = make_rays(data, self.plan, img, rows, cols, self.device)
        return RayBatch(o, d, t, None, None if bg is None else bg.to(self.device)), gt

    def rays_for_camera(self, cameras: Cameras, h: int, w: int, data: DataparserOutputs) -> RayBatch:
        """Rays of an arbitrary camera (index 0 of ``cameras``) with the split's conventions (render paths)."""
        rows = torch.arange(h).repeat_interleave(w)
        cols = torch.arange(w).repeat(h)
        img = torch.zeros(h * w, dtype=torch.long)
        o, d, t = make_rays(data, self.plan, img, rows, cols, self.device, cameras=cameras)
        bg = self._background(h * w, training=False)
        return RayBatch(o, d, t, None, None if bg is None else bg.to(self.device))


def _subset(data: DataparserOutputs, fraction: float, seed: int) -> DataparserOutputs:
    n = len(data.images)
    k = max(1, int(round(n * fraction)))
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(n, generator=g)[:k].sort().values
    return dataclasses.replace(
        data,
        images=SubsetSource(data.images, idx.numpy()),
        masks=None if data.masks is None else SubsetSource(data.masks, idx.numpy()),
        cameras=data.cameras[idx],
        image_names=[data.image_names[i] for i in idx.tolist()],
        frame_index=None if data.frame_index is None else [data.frame_index[i] for i in idx.tolist()],
    )
