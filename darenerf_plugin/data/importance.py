r"""Hierarchical training for multi-view video (DyNeRF's ISG / IST importance sampling), the ``hierarchical`` sampler.

DaReNeRF (supplementary E.1) follows DyNeRF's hierarchical training for 100k steps: stage 1 (10k) and stage 2 (50k)
draw rays by *global-median-based* weights (ISG) with gamma = 0.02, stage 3 (40k) by *temporal-difference-based*
weights (IST) with "gamma" = 0.2. Stage lengths here are fractions of the run (0.1 / 0.5 / 0.4).

Formulas (pixel p of frame t of camera c; I in [0, 1], i.e. uint8 / 255; the mean runs over the 3 channels):

* median image ``M_c(p)``: the per-pixel temporal median of camera c over the frames used (the *lower* median
  ``sorted(I)[(T - 1) // 2]``, so it stays an exact uint8 value, as ``torch.median`` gives it in K-Planes);
* ISG: ``w(c, t, p) = mean_rgb  d^2 / (d^2 + gamma^2)``,  ``d = I_{c,t}(p) - M_c(p)``  (values in [0, 1));
* IST: ``w(c, t, p) = max(alpha, mean_rgb  max_{1 <= |s| <= S, 0 <= t+s < T} |I_{c,t}(p) - I_{c,t+s}(p)|)``
  with S = 25 frames and alpha the floor.

A ray's probability is its weight over the sum of all weights of the stage (over cameras, frames and pixels).
ISG has no floor (as in DyNeRF, HexPlane and K-Planes): a pixel that never leaves the median is not drawn in
stages 1-2, and is reached in stage 3 through IST's floor; a stage whose weights are all zero (a still clip)
falls back to uniform sampling.
Stage 1 draws only keyframes (every ``keyframe_every``-th frame, HexPlane's ``key_f_num`` = 30; DyNeRF trains on
keyframes first): with equal gammas that is the only difference between stages 1 and 2, which is how we read
"stage one ... gamma = 0.02; stage two is also ... gamma = 0.02". The stage-3 "gamma = 0.2" can only be IST's alpha
(IST has no gamma; HexPlane calls it ``stage_3_alpha``, default 0.1).

Where upstream implementations differ, and what we follow:

* Baseline image: DyNeRF and K-Planes use the temporal **median**; HexPlane's code uses the temporal **mean**
  (``global_mean_rgb``). We follow the median (the paper says "global-median-based").
* gamma: DyNeRF / K-Planes 1e-3 with keyframes, else 2e-2; HexPlane stage 1 1e-3, stage 2 2e-2. DaReNeRF says
  2e-2 for both ISG stages: our defaults.
* IST: K-Planes takes the max over shifts 1..25 in both directions with **zero padding** at the clip ends (edge
  frames then compare against black) and computes it on **0..255 values**, so its alpha = 0.1 floor is effectively
  0.1 / 255 in [0, 1] units (a quirk). HexPlane compares against **one random frame** within +-25 per batch
  (clamp 0.1, [0, 1] values). We follow DyNeRF's definition as K-Planes computes it (max over all shifts), on
  [0, 1] values so that alpha means what the papers say, without zero padding (shifts leaving the clip are skipped).
* Normalisation: K-Planes and DyNeRF normalise over all (camera, frame, pixel); HexPlane picks a camera and frame
  uniformly and then pixels of that one image by weight (every batch from one image). We sample the global
  distribution, each ray independently.
* Resolution: K-Planes computes weights once at 4x down and expands each to a 2x2 block at the 2x training
  resolution. ``weight_block`` = b stores the *sum* of the weights of each b x b block (exact totals) and draws a
  pixel uniformly inside the chosen block; b = 1 is exact per-pixel sampling.

Cost: the median, ISG and IST are computed camera by camera from the memory-mapped frame cache, in row (and time)
tiles of about ``chunk_megabytes``, so memory stays bounded whatever the dataset size. Each camera's weights are
stored as running sums along image rows (float32 [T, H/b, W/b]), beside the frame cache with the median image and
the per-row totals, keyed by the frame cache's key plus gamma / alpha / shift / block. A batch of n rays costs a
binary search over the per-frame totals (cameras x frames), then a vectorised bisection of the chosen frames'
running row totals and one of the chosen rows' running weights (memmap gathers of n values, log2(H/b) + log2(W/b)
times): O(n log(HW)), no multinomial over the billions of pixels of a real capture.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from darenerf_plugin.configs.base import builds
from darenerf_plugin.data.dataparser import DataparserOutputs
from darenerf_plugin.data.rig_spacing import rig_spacing_degrees
from darenerf_plugin.data.samplers import PixelSampler, PixelSamplerConfig, SamplerContext
from darenerf_plugin.data.video_cache import CameraFrames, VideoFrameSource, derived_cache, derived_path, open_npy
from darenerf_plugin.errors import ConfigError

CUM_DTYPE = np.float32
"""Stored precision of the row-cumulative weights (running sums are accumulated in float64, then rounded)."""


# ------------------------------------------------------------------------------------------------ formulas
def rows_per_chunk(frames: int, width: int, channels: int, budget_bytes: int) -> int:
    """How many image rows of all ``frames`` fit in ``budget_bytes`` of uint8 (at least 1)."""
    return max(1, budget_bytes // max(1, frames * width * channels))


def temporal_median(frames: np.ndarray, budget_bytes: int = 64 << 20) -> np.ndarray:
    """Per-pixel lower temporal median (H, W, 3) uint8 of frames (T, H, W, 3) uint8, row tile by row tile."""
    t, h, w, c = frames.shape
    k = (t - 1) // 2
    out = np.empty((h, w, c), np.uint8)
    step = rows_per_chunk(t, w, c, budget_bytes)
    for r in range(0, h, step):
        tile = np.array(frames[:, r:r + step])  # one copy of the tile; partition sorts it in place
        tile.partition(k, axis=0)
        out[r:r + step] = tile[k]
    return out


def isg_frame(frame: np.ndarray, median: np.ndarray, gamma: float) -> np.ndarray:
    """ISG weights (H, W) float32 of one frame: mean over RGB of d^2 / (d^2 + gamma^2), d in [0, 1] units."""
    d = (frame.astype(np.float32) - median.astype(np.float32)) / 255.0
    d2 = d * d
    return (d2 / (d2 + np.float32(gamma) ** 2)).mean(axis=-1)


def sliding_max_min(x: np.ndarray, radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Max and min over the window [t - radius, t + radius] clipped to [0, T) along axis 0 (van Herk / Gil-Werman,
    three passes whatever the radius).

    Replicating the first and last frames as padding gives the clipped window's extremes exactly (the replicated
    values belong to the clipped window whenever the window crosses an end).
    """
    t = x.shape[0]
    size = 2 * radius + 1
    n_blocks = -(-(t + 2 * radius) // size)
    pad_end = n_blocks * size - t - radius
    padded = np.concatenate([np.repeat(x[:1], radius, 0), x, np.repeat(x[-1:], pad_end, 0)], axis=0)
    blocks = padded.reshape(n_blocks, size, *x.shape[1:])
    out = []
    for acc in (np.maximum, np.minimum):
        prefix = acc.accumulate(blocks, axis=1).reshape(padded.shape)
        suffix = acc.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].reshape(padded.shape)
        # window of original frame i = padded [i, i + size - 1]: suffix of its start block, prefix of its end block
        out.append(acc(suffix[:t], prefix[size - 1: size - 1 + t]))
    return out[0], out[1]


def ist_tile(frames: np.ndarray, shift: int, alpha: float) -> np.ndarray:
    """IST weights (T, h, w) float32 of a tile of all frames (T, h, w, 3) uint8.

    max over |s| <= shift of |I_t - I_{t+s}| equals max(window_max - I_t, I_t - window_min) (s = 0 adds 0), so the
    window extremes give it in uint8 without any of the 2 x 25 shifted differences.
    """
    wmax, wmin = sliding_max_min(frames, shift)
    diff = np.maximum(wmax - frames, frames - wmin)  # uint8, no overflow: wmin <= I <= wmax
    return np.maximum(diff.mean(axis=-1, dtype=np.float32) / 255.0, np.float32(alpha))


def block_sum(w: np.ndarray, block: int) -> np.ndarray:
    """Sums over block x block tiles of the last two axes (partial tiles at the far edges sum what they hold)."""
    if block == 1:
        return w
    *lead, h, wd = w.shape
    hb, wb = -(-h // block), -(-wd // block)
    padded = np.zeros((*lead, hb * block, wb * block), np.float32)
    padded[..., :h, :wd] = w
    return padded.reshape(*lead, hb, block, wb, block).sum(axis=(-3, -1))


# ------------------------------------------------------------------------------------------------ caches
def row_cumulative(w: np.ndarray) -> np.ndarray:
    """Running sums along the last axis (float64 accumulation, stored as float32): what the sampler bisects."""
    return np.cumsum(w, axis=-1, dtype=np.float64).astype(CUM_DTYPE)


def _kernels():
    """The compiled weight kernels (kernels/importance_cpu.cpp: fused per row, all cores), or None: NumPy twins."""
    from darenerf_plugin.kernels import native

    return native.load()


def _tensor(a: np.ndarray) -> torch.Tensor:
    """A tensor view of (a contiguous copy of) ``a``; read-only memmap tiles are fine: the kernels only read."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
        return torch.from_numpy(np.ascontiguousarray(a))


def median_image(frames: np.ndarray, budget: int) -> np.ndarray:
    """:func:`temporal_median` of a camera, by the compiled kernel when there is one (row tiles within budget)."""
    mod = _kernels()
    if mod is None:
        return temporal_median(frames, budget)
    t, h, w, c = frames.shape
    out = np.empty((h, w, c), np.uint8)
    step = rows_per_chunk(t, w, c, budget)
    for r in range(0, h, step):
        out[r:r + step] = mod.temporal_median_u8(_tensor(frames[:, r:r + step])).numpy()
    return out


def _isg_frames(frames: np.ndarray, median: np.ndarray, gamma: float, block: int,
                budget: int = 64 << 20) -> Iterator[np.ndarray]:
    mod = _kernels()
    if mod is None:
        for t in range(frames.shape[0]):
            yield row_cumulative(block_sum(isg_frame(frames[t], median, gamma), block))[None]
        return
    t_all, h, w, c = frames.shape
    t_step = max(1, min(t_all, budget // (h * w * (c + 4))))  # uint8 frames + float32 weights within the budget
    med = _tensor(median)
    for t0 in range(0, t_all, t_step):
        out = mod.isg_weights(_tensor(frames[t0:t0 + t_step]), med, float(gamma), block == 1).numpy()
        yield out if block == 1 else row_cumulative(block_sum(out, block))


def _ist_frames(frames: np.ndarray, shift: int, alpha: float, block: int, budget: int) -> Iterator[np.ndarray]:
    """IST weights frame chunk by frame chunk; each chunk is computed in row tiles holding its +-shift halo."""
    mod = _kernels()
    t_all, h, w, c = frames.shape
    t_step = max(1, min(t_all, budget // (h * w * 4)))  # the float32 output chunk stays within the budget
    rows = rows_per_chunk(t_step + 2 * shift, w, c, budget)
    for t0 in range(0, t_all, t_step):
        t1 = min(t_all, t0 + t_step)
        lo, hi = max(0, t0 - shift), min(t_all, t1 + shift)
        out = np.empty((t1 - t0, h, w), np.float32)
        for r in range(0, h, rows):
            tile = np.asarray(frames[lo:hi, r:r + rows])
            # windows clipped to the tile equal windows clipped to the clip: the tile spans t0-S .. t1+S
            if mod is not None:  # whole rows are in the tile: the kernel also forms the running row sums
                out[:, r:r + rows] = mod.ist_weights(_tensor(tile), shift, float(alpha), t0 - lo, t1 - lo,
                                                     block == 1).numpy()
            else:
                out[:, r:r + rows] = ist_tile(tile, shift, alpha)[t0 - lo: t1 - lo]
        yield out if (mod is not None and block == 1) else row_cumulative(block_sum(out, block))


@dataclasses.dataclass(frozen=True)
class WeightTable:
    """One weight kind over all training cameras, ready for sampling.

    Attributes:
        row_cum: per camera, (T, Hb, Wb) float32 running sums of the (block) weights along each row, memory-mapped
            (the weights themselves are the differences; the last column is the row's total).
        frame_row_cum: (C * T, Hb) float64 running sums of the row totals of each frame (global frame c * T + t).
        frame_totals: (C * T,) float64 total weight per frame.
    """

    row_cum: list[np.ndarray]
    frame_row_cum: np.ndarray
    frame_totals: np.ndarray

    def weights(self, camera: int) -> np.ndarray:
        """The (block) weights (T, Hb, Wb) of one camera, recovered from the running sums (tests, inspection)."""
        cum = np.asarray(self.row_cum[camera], dtype=np.float64)
        return np.diff(cum, axis=-1, prepend=0.0)


def _row_totals(row_cum: np.ndarray) -> Iterator[np.ndarray]:
    for t in range(row_cum.shape[0]):
        yield np.asarray(row_cum[t, :, -1], dtype=np.float64)[None]


def _tap_totals(chunks: Iterable[np.ndarray], totals: list[np.ndarray]) -> Iterator[np.ndarray]:
    """Pass running-sum chunks through, keeping their last column (the row totals) on the side."""
    for chunk in chunks:
        totals.append(chunk[..., -1].astype(np.float64))
        yield chunk


class WeightProgress:
    """Progress of the weight precompute on stderr: one line per camera at most every ``every`` seconds, with the
    time so far and an estimate of the time left (from the cameras done so far)."""

    def __init__(self, label: str, total: int, every: float = 10.0, stream=None):
        import sys

        self.label, self.total, self.every = label, total, every
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = time.perf_counter()
        self.last = -float("inf")
        self.done = 0

    def step(self) -> None:
        self.done += 1
        now = time.perf_counter()
        if now - self.last < self.every and self.done < self.total:
            return
        self.last = now
        spent = now - self.t0
        left = spent / self.done * (self.total - self.done)
        tail = f", about {_minutes(left)} left" if self.done < self.total else ""
        print(f"[darenerf] importance weights {self.label}: camera {self.done}/{self.total}, {_minutes(spent)}"
              f"{tail}", file=self.stream, flush=True)


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 90 else f"{seconds / 60:.1f} min"


def _require_room(cams: list[CameraFrames], kind: str, params: dict, block: int) -> None:
    """Size the disk for the weight tables of every camera not cached yet, before the first is computed."""
    from darenerf_plugin.utils.diskspace import require_free

    key = dict(params, block=block)
    todo = [(cam, shape) for cam, shape in ((c, _table_shape(c, block)) for c in cams)
            if open_npy(derived_path(cam, kind, key, shape, CUM_DTYPE), shape, CUM_DTYPE) is None]
    if not todo:
        return
    need = 0
    for cam, (t, bh, bw) in todo:
        need += t * bh * bw * np.dtype(CUM_DTYPE).itemsize + t * bh * 8  # the table and its row totals
        if kind == "isg":
            need += cam.hw[0] * cam.hw[1] * 3  # the median image
    require_free(todo[0][0].path.parent.parent / "derived", need,
                 f"the {kind.upper()} weights of {len(todo)} camera(s)",
                 "free space, or put the caches on another disk (--dataparser.cache-root DIR)")


def _table_shape(cam: CameraFrames, block: int) -> tuple[int, int, int]:
    h, w = cam.hw
    return cam.count, -(-h // block), -(-w // block)


def build_table(cams: list[CameraFrames], kind: Literal["isg", "ist"], params: dict, block: int,
                budget: int, progress: WeightProgress | None = None) -> WeightTable:
    """Compute (or load from the cache) one kind of weights for every camera, one camera at a time.

    Each camera's frames are read through a private memory map dropped after that camera, so the pages a pass
    touches are unmapped again (resident memory follows one camera, not the dataset); the row totals are kept
    from the chunks as they are written, not read back.
    """
    _require_room(cams, kind, params, block)
    cums, rows = [], []
    for cam in cams:
        frames = np.load(cam.ensure(), mmap_mode="r")
        _, h, w, _ = frames.shape
        shape = _table_shape(cam, block)
        key = dict(params, block=block)
        tapped: list[np.ndarray] = []
        if kind == "isg":
            median = np.array(derived_cache(cam, "median", {"rule": "lower"}, (1, h, w, 3), np.uint8,
                                            lambda: [median_image(frames, budget)[None]])[0])
            weights = _isg_frames(frames, median, params["gamma"], block, budget)
        else:
            weights = _ist_frames(frames, params["shift"], params["alpha"], block, budget)
        # generators: nothing is computed unless derived_cache finds no complete file
        cum = derived_cache(cam, kind, key, shape, CUM_DTYPE, lambda: _tap_totals(weights, tapped))
        totals = derived_cache(cam, f"{kind}-rows", key, shape[:2], np.float64,
                               lambda: [np.concatenate(tapped)] if tapped else _row_totals(cum))
        cums.append(cum)
        rows.append(np.array(totals))
        del frames, totals
        if progress is not None:
            progress.step()
    row_totals = np.concatenate(rows)
    return WeightTable(row_cum=cums, frame_row_cum=np.cumsum(row_totals, axis=1),
                       frame_totals=row_totals.sum(axis=1))


def bisect_right(get: Callable[[np.ndarray], np.ndarray], target: np.ndarray, size: int) -> np.ndarray:
    """Vectorised binary search: per query k, the first index i in [0, size) with ``cum_k[i] > target[k]``
    (``size - 1`` if none), where ``get(idx)`` returns ``cum_k[idx[k]]`` for every k and each ``cum_k`` is
    non-decreasing. ceil(log2(size)) gathers of one value per query."""
    lo = np.zeros(len(target), np.int64)
    hi = np.full(len(target), size - 1, np.int64)
    for _ in range(max(1, int(size - 1).bit_length())):
        mid = (lo + hi) // 2
        right = get(mid) <= target
        lo = np.where(right, mid + 1, lo)
        hi = np.where(right, hi, mid)
    return np.minimum(lo, size - 1)


# ------------------------------------------------------------------------------------------------ sampler
@dataclasses.dataclass
class HierarchicalSamplerConfig(PixelSamplerConfig):
    """DyNeRF hierarchical training: ISG on keyframes, ISG on all frames, then IST (video datasets only)."""

    # a saved config without wide_rig_degrees was trained with the stage fractions on every rig
    SAVED_BEFORE_DEFAULTS = {"wide_rig_degrees": None}

    stage_fractions: tuple[float, float, float] = (0.1, 0.5, 0.4)
    """Fractions of max_steps spent in stages 1 / 2 / 3 (DaReNeRF: 10k / 50k / 40k of 100k)."""
    isg_gamma_stage1: float = 0.02
    """ISG gamma of stage 1 (DaReNeRF 0.02; DyNeRF / HexPlane 1e-3)."""
    isg_gamma_stage2: float = 0.02
    """ISG gamma of stage 2 (DaReNeRF, DyNeRF, HexPlane: 0.02)."""
    keyframe_every: int = 30
    """Stage 1 draws only frames 0, N, 2N, ... (HexPlane nv3d key_f_num = 30); 1 = every frame."""
    ist_alpha: float = 0.2
    """IST floor alpha, in [0, 1] colour units (DaReNeRF's stage-3 "gamma" 0.2; DyNeRF / HexPlane 0.1)."""
    ist_shift: int = 25
    """IST compares each frame with the frames up to this many steps away (DyNeRF, HexPlane, K-Planes: 25)."""
    ist_warmup: float = 0.0
    """Fraction of max_steps drawn by the IST weights before the ISG stages, which then share the remaining steps
    in their stage fractions; 0 = DyNeRF's order (ISG first). Meant to let the coarse grids settle the static
    geometry before ISG concentrates the draws on the moving pixels: 0.2 learned a wide 6-camera rig that the
    shipped stages did not, and trapped DaReNeRF on a 16-camera one (BENCHMARKS.md, "The sparse-rig trap over
    samplers and seeds")."""
    wide_rig_degrees: float | None = 13.0
    """On a rig whose neighbouring training cameras stand at least this many degrees apart as the scene sees them
    (the median over the cameras, ``darenerf_plugin/data/rig_spacing.py``), IST draws from the first step and the
    ISG stages are skipped (stage fractions (0, 0, 1), no IST warm-up). On such rigs the ISG stages, which spend
    the first steps on the moving pixels (whose geometry a few far-apart views pin down poorly), let 12 runs of
    the 20 measured settle a static geometry too near within the first few hundred steps, which the rest of the
    run does not undo; with IST from the start 1 of 20 did. The threshold lies between the widest
    rig measured where the ISG stages were better (10.7 degrees) and the narrowest wide one (14.0); the shared
    kitchen and studio and a 16-camera arc (about 5 degrees) keep the stages (BENCHMARKS.md, "The sparse-rig
    trap: a rule from the rig's spacing"). None = the stage fractions on every rig. Needs the cameras' depth
    bounds from the dataparser (the plenoptic one gives them); without them the stage fractions hold."""
    weight_block: int = 1
    """Store one weight per block x block pixels (the block's sum) and draw uniformly inside the chosen block;
    1 = per-pixel weights. K-Planes' recipe amounts to 2 at the 2x training resolution."""
    uniform_fraction: float = 0.0
    """Share of each batch drawn uniformly over the stage's frames and pixels instead of by weight: the sampling
    density becomes (1 - f) * weights + f * uniform, a floor that keeps the parts of the scene that never move in
    view of the training rays. 0 = by weight alone (DyNeRF, HexPlane, K-Planes); 0.25 lowered both DaReNeRF and
    HexPlane on the kitchen video (BENCHMARKS.md, "Where DaReNeRF's fitting deficit comes from")."""
    chunk_megabytes: int = 64
    """Memory budget of one tile of frames while computing the median and IST."""


def training_rig_spacing(data: DataparserOutputs, source: VideoFrameSource) -> float | None:
    """The training cameras' spacing in degrees (:func:`rig_spacing_degrees`), or None where the dataparser gives
    no per-camera depth bounds (``metadata["camera_bounds"]``) or the rig has one camera."""
    bounds = data.metadata.get("camera_bounds")
    n = len(source.cameras)
    if bounds is None or n < 2 or len(bounds) != n:
        return None
    # the video split lists each camera's frames together: one pose per camera
    c2w = data.cameras.c2w[:: source.frames_per_camera][:n].double().numpy()
    try:
        return rig_spacing_degrees(c2w, np.asarray(bounds, float))
    except ValueError:  # no common viewing direction, or a camera at the scene point: no spacing to speak of
        return None


@builds(HierarchicalSamplerConfig)
class HierarchicalSampler(PixelSampler):
    """Flat pixel indices drawn by ISG / IST weights, staged by training step.

    Args:
        config: sampler config.
        data: the training split; its images must be a :class:`VideoFrameSource` (the Plenoptic parser's).
        context: run facts (``max_steps`` sets the stage lengths). Box candidates are ignored: video scenes use
            NDC rays, where every ray is valid.
    """

    config: HierarchicalSamplerConfig

    def __init__(self, config: HierarchicalSamplerConfig, data: DataparserOutputs, context: SamplerContext):
        super().__init__(config, data, context)
        c = config
        if len(c.stage_fractions) != 3 or any(f < 0 for f in c.stage_fractions) or \
                abs(sum(c.stage_fractions) - 1) > 1e-6:
            raise ConfigError(f"--datamanager.sampler.stage-fractions must be three non-negative numbers summing to 1, "
                              f"got {c.stage_fractions}")
        for name in ("isg_gamma_stage1", "isg_gamma_stage2"):
            if not getattr(c, name) > 0:
                raise ConfigError(f"--datamanager.sampler.{name.replace('_', '-')} must be > 0")
        if not 0 <= c.ist_alpha <= 1:
            raise ConfigError(f"--datamanager.sampler.ist-alpha must be in [0, 1], got {c.ist_alpha}")
        if not 0 <= c.ist_warmup < 1:
            raise ConfigError(f"--datamanager.sampler.ist-warmup must be in [0, 1), got {c.ist_warmup}")
        if c.wide_rig_degrees is not None and not c.wide_rig_degrees > 0:
            raise ConfigError(f"--datamanager.sampler.wide-rig-degrees must be > 0 (or None), got {c.wide_rig_degrees}")
        if not 0 <= c.uniform_fraction <= 1:
            raise ConfigError(f"--datamanager.sampler.uniform-fraction must be in [0, 1], got {c.uniform_fraction}")
        for name in ("ist_shift", "keyframe_every", "weight_block", "chunk_megabytes"):
            if getattr(c, name) < 1:
                raise ConfigError(f"--datamanager.sampler.{name.replace('_', '-')} must be >= 1")
        source = data.images
        if not isinstance(source, VideoFrameSource):
            raise ConfigError("the hierarchical sampler needs multi-view video (the plenoptic dataparser) with "
                              "--datamanager.train-fraction 1; use the uniform sampler otherwise")
        self.source = source
        self.hw = source.hw
        self.frames = source.frames_per_camera
        self.spacing = training_rig_spacing(data, source)
        self.wide_rig = c.wide_rig_degrees is not None and self.spacing is not None and \
            self.spacing >= c.wide_rig_degrees
        m, f = context.max_steps, ((0.0, 0.0, 1.0) if self.wide_rig else c.stage_fractions)
        self.warmup_end = w = 0 if self.wide_rig else int(round(c.ist_warmup * m))
        self.boundaries = (w + int(round(f[0] * (m - w))), w + int(round((f[0] + f[1]) * (m - w))))
        self.stages: list[tuple[WeightTable, np.ndarray | None] | None] = [None, None, None]
        self._frame_cdf: list[np.ndarray | None] = [None, None, None]
        self._allowed: list[Tensor | None] = [None, None, None]
        self._uniform: list[bool] = [False, False, False]
        self._prepared = False

    def prepare(self) -> None:
        """Compute (or load from the cache) the weights of every stage the run reaches.

        Called by the first :meth:`sample`, not at construction: evaluation and rendering build the datamanager
        too, and must not decode training videos or compute weights they never use.
        """
        if self._prepared:
            return
        c = self.config
        budget, b, cams = c.chunk_megabytes << 20, c.weight_block, self.source.cameras
        b0, b1 = self.boundaries
        lengths = (b0 - self.warmup_end, b1 - b0, self.context.max_steps - b1)
        key = np.zeros(self.frames, bool)
        key[:: c.keyframe_every] = True
        specs = [("isg", {"gamma": c.isg_gamma_stage1}, np.tile(key, len(cams))),
                 ("isg", {"gamma": c.isg_gamma_stage2}, None),
                 ("ist", {"alpha": c.ist_alpha, "shift": c.ist_shift}, None)]
        tables: dict[str, WeightTable] = {}
        for s, (kind, params, mask) in enumerate(specs):
            if lengths[s] <= 0 and s < 2:
                continue  # a stage the run never reaches (stage 3 is also the fallback past max_steps)
            name = f"{kind}{sorted(params.items())}"
            if name not in tables:
                label = f"{kind.upper()} ({', '.join(f'{k} {v}' for k, v in sorted(params.items()))})"
                tables[name] = build_table(cams, kind, params, b, budget,  # type: ignore[arg-type]
                                           WeightProgress(label, len(cams)))
            table = tables[name]
            totals = table.frame_totals if mask is None else np.where(mask, table.frame_totals, 0.0)
            self.stages[s] = (table, mask)
            self._frame_cdf[s] = np.cumsum(totals)
            # e.g. a perfectly static clip under ISG (no pixel differs from the median): fall back to uniform
            allowed = np.arange(len(totals)) if mask is None else np.nonzero(mask)[0]
            self._allowed[s] = torch.from_numpy(allowed)
            self._uniform[s] = not totals.sum() > 0
        self._prepared = True

    def stage(self, step: int) -> int:
        """0, 1 or 2: the stage of a training step (2, IST, during the warm-up too)."""
        if step < self.warmup_end:
            return 2
        return 0 if step < self.boundaries[0] else (1 if step < self.boundaries[1] else 2)

    def sample(self, n: int, step: int, generator: torch.Generator) -> Tensor:
        self.prepare()
        s = self.stage(step)
        if self._uniform[s]:  # the stage has no weight at all: uniform over its frames
            return self._uniform_pixels(n, s, generator)
        k = int(round(self.config.uniform_fraction * n))
        if k == 0:  # by weight alone (with f = 0 the random stream is the same as without the option)
            return self._weighted_pixels(n, s, generator)
        parts = [self._weighted_pixels(n - k, s, generator)] if k < n else []
        return torch.cat(parts + [self._uniform_pixels(k, s, generator)])

    def _uniform_pixels(self, n: int, s: int, generator: torch.Generator) -> Tensor:
        """n flat indices uniform over the frames stage s may draw (keyframes in stage 1) and their pixels."""
        allowed = self._allowed[s]
        assert allowed is not None
        h, w = self.hw
        u = torch.rand(n, 3, generator=generator, dtype=torch.float64)
        frame = allowed[(u[:, 0] * len(allowed)).long().clamp(max=len(allowed) - 1)]
        rows, cols = (u[:, 1] * h).long().clamp(max=h - 1), (u[:, 2] * w).long().clamp(max=w - 1)
        return frame * (h * w) + rows * w + cols

    def _weighted_pixels(self, n: int, s: int, generator: torch.Generator) -> Tensor:
        """n flat indices drawn by stage s's weights (frame, then row, then column)."""
        stage = self.stages[s]
        assert stage is not None
        table = stage[0]
        h, w = self.hw
        u = torch.rand(n, 3, generator=generator, dtype=torch.float64)
        cdf = self._frame_cdf[s]
        assert cdf is not None
        u = u.numpy()
        # 1. a frame (camera x time) by its total weight; zero-weight frames have empty CDF steps
        frame = np.minimum(np.searchsorted(cdf, u[:, 0] * cdf[-1], side="right"), len(cdf) - 1)
        # 2. a (block) row of that frame by bisecting its running row totals
        frc = table.frame_row_cum
        hb = frc.shape[1]
        rb = bisect_right(lambda i: frc[frame, i], u[:, 1] * frc[frame, hb - 1], hb)
        # 3. a (block) column of that row by bisecting the row's running weights in the camera's memmap
        cam, t = np.divmod(frame, self.frames)
        cb = np.empty(n, np.int64)
        for c in np.unique(cam):
            sel = np.nonzero(cam == c)[0]
            cum, ts, rs = table.row_cum[int(c)], t[sel], rb[sel]
            wb = cum.shape[2]
            total = np.asarray(cum[ts, rs, wb - 1], dtype=np.float64)
            cb[sel] = bisect_right(lambda i: cum[ts, rs, i], u[sel, 2] * total, wb)
        b = self.config.weight_block
        if b > 1:  # a uniform pixel inside the chosen block (blocks at the far edges may be partial)
            jitter = torch.rand(n, 2, generator=generator, dtype=torch.float64).numpy()
            rows = rb * b + (jitter[:, 0] * np.minimum(b, h - rb * b)).astype(np.int64)
            cols = cb * b + (jitter[:, 1] * np.minimum(b, w - cb * b)).astype(np.int64)
        else:
            rows, cols = rb, cb
        return torch.from_numpy(frame * (h * w) + rows * w + cols)

    def describe(self) -> str:
        c = self.config
        b0, b1 = self.boundaries
        m = self.context.max_steps
        w = self.warmup_end
        ist = f"IST alpha {c.ist_alpha} (+-{c.ist_shift} frames)"
        stages = [(ist, 0, w), (f"ISG gamma {c.isg_gamma_stage1} on keyframes (every {c.keyframe_every})", w, b0),
                  (f"ISG gamma {c.isg_gamma_stage2}", b0, b1),
                  (ist, b1, m)]
        # a stage that a short run never reaches is left out, rather than said as "steps 5-4"
        used = ", ".join(f"{name} steps {a}-{b - 1}" for name, a, b in stages if b > a)
        return (f"hierarchical: {used}; weights per {c.weight_block}x{c.weight_block} block"
                + (f"; {c.uniform_fraction:g} of each batch uniform" if c.uniform_fraction > 0 else ""))

    def reason(self) -> str:
        c = self.config
        if self.spacing is None:
            return "no per-camera depth bounds from the dataparser: the stage fractions, whatever the rig's spacing"
        said = f"training cameras {self.spacing:.1f} degrees apart as the scene sees them"
        if c.wide_rig_degrees is None:
            return f"{said}; the stage fractions on every rig (wide_rig_degrees None)"
        if self.wide_rig:
            return (f"{said} (>= wide_rig_degrees {c.wide_rig_degrees:g}): IST from the first step, "
                    "the ISG stages skipped")
        return f"{said} (< wide_rig_degrees {c.wide_rig_degrees:g}): the stage fractions"
