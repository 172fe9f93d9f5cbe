"""Plenoptic video / Neural 3D Video (DyNeRF, Li et al. CVPR 2022): ``camNN.mp4`` plus ``poses_bounds.npy``.

Layout::

    <scene>/cam00.mp4 ... camNN.mp4   one synchronised video per camera (ids may have gaps: the authors removed
                                      broken streams)
    <scene>/poses_bounds.npy          LLFF format (see data_parsers/llff.py), row i = the i-th video present in
                                      sorted file-name order; hwf = [2028, 2704, f] for the native GoPro videos

Videos are the files named ``cam<digits>.mp4`` (the dataset's documented pattern). Cameras are dropped by *file
name* (``drop_cameras``), never by position: coffee_martini's ``cam13`` is out of sync (Neural_3D_Video #5) and
should be dropped with ``--dataparser.drop-cameras cam13``; MixVoxels and K-Planes delete sorted position 12 (the
same video, and the reason position-based fixes break on other scenes). A dropped camera's pose row goes with it.

Split: ``cam00`` (the centre camera) is the test camera, every frame of it; all other cameras train. Time of frame i
of the T frames used is ``i / (T - 1)`` in [0, 1] (models map it to [-1, 1] as HexPlane and K-Planes do).
``max_frames`` = 300 follows every benchmark (flame_salmon_1 has 1200 frames; K-Planes stops at 300, HexPlane
expects a trimmed copy, HexPlane #25).

Resolution: an integer area-downscaling factor. ``downscale = 0`` (auto) picks the smallest factor that brings the
width to at most ``auto_max_width`` = 1352, i.e. K-Planes' and DaReNeRF's 2x (1352x1014) on the native 2704x2028
videos and 1x on small captures. HexPlane's 1024x768 (a non-integer 2.640625x) is not offered.

Poses: LLFF column fix, scaling so the nearest bound becomes 1/0.75, recentring (HexPlane's
``neural_3D_dataset_NDC``), NDC with near plane 1 and HexPlane's / DaReNeRF's (supplementary E.1) NDC box
[-2.5, -2, -1] .. [2.5, 2, 1].

Frames are decoded once into a per-camera uint8 cache (:mod:`darenerf_plugin.data.video_cache`) by
``images.load_all()`` (or on first access); ``get_outputs`` reads only the video headers.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import warnings
from pathlib import Path

import numpy as np
import torch

from darenerf_plugin.configs.base import builds
from darenerf_plugin.data import poses as P
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.dataparser import DataParser, DataParserConfig, DataparserOutputs, Split
from darenerf_plugin.data.video_cache import CameraFrames, VideoFrameSource, VideoInfo, default_cache_root, probe_video
from darenerf_plugin.errors import DataError, RunWarning
from darenerf_plugin.registry import DataParserSpecification
from darenerf_plugin.utils.io import confined_path, list_confined

VIDEO_PATTERN = re.compile(r"^cam\d+\.mp4$")
"""The dataset's file naming: cam00.mp4, cam01.mp4, ..."""


@dataclasses.dataclass
class PlenopticDataParserConfig(DataParserConfig):
    """Plenoptic / Neural 3D Video multi-camera video (camNN.mp4 + poses_bounds.npy)."""

    # a saved config without world_far_scale was trained when the box ended at the far bound
    SAVED_BEFORE_DEFAULTS = {"world_far_scale": 1.0}

    downscale: int = 0
    """Integer area-downscaling factor; 0 = auto: the smallest factor giving a width <= auto_max_width."""
    auto_max_width: int = 1352
    """Width bound of the automatic factor (1352 = the paper's and K-Planes' 2x of the native 2704)."""
    drop_cameras: tuple[str, ...] = ()
    """Cameras to leave out, by file name (e.g. cam13 for coffee_martini, whose stream is out of sync)."""
    test_cameras: tuple[str, ...] = ("cam00",)
    """Cameras held out for testing, by file name (the convention: cam00, the centre camera)."""
    frame_start: int = 0
    """First frame used."""
    max_frames: int = 300
    """Number of frames used from frame_start (benchmarks: the first 300); 0 = all."""
    cache_root: Path | None = None
    """Frame / weight cache folder; None = $XDG_CACHE_HOME/darenerf or ~/.cache/darenerf. Must lie outside the
    dataset folder."""
    poses_bounds_file: str = "poses_bounds.npy"
    """LLFF pose array, relative to the dataset folder (one row per video, sorted)."""
    bd_factor: float = 0.75
    """Scale so the nearest bound becomes 1 / bd_factor (HexPlane: 0.75; K-Planes DyNeRF: 0.95)."""
    world_far_scale: float = P.WORLD_FAR_SCALE
    """World-space rays only (NDC off): multiplier on the far depth bound for the scene box and the rays' far
    distance. At 1 the farthest surface the bounds record lies on the box's far face; above 1 it lies inside."""
    ndc_box_min: tuple[float, float, float] = (-2.5, -2.0, -1.0)
    """Scene box minimum in NDC units (HexPlane nv3d.yaml; DaReNeRF supplementary E.1)."""
    ndc_box_max: tuple[float, float, float] = (2.5, 2.0, 1.0)
    """Scene box maximum in NDC units."""


def _camera_name(name: str) -> str:
    return name[:-4] if name.endswith(".mp4") else name


@dataclasses.dataclass(frozen=True)
class _Rig:
    videos: list[VideoInfo]  # kept cameras, sorted by name
    c2w: np.ndarray  # (C, 3, 4) normalised
    intrinsics: np.ndarray  # (C, 4) fx, fy, cx, cy at the training resolution
    bounds: np.ndarray  # (C, 2) normalised
    factor: int
    start: int
    count: int
    hw: tuple[int, int]
    cache_root: Path
    metadata: dict


@builds(PlenopticDataParserConfig)
class PlenopticDataParser(DataParser):
    config: PlenopticDataParserConfig

    def __init__(self, config: PlenopticDataParserConfig):
        super().__init__(config)
        c = config
        for name, value, low in (("downscale", c.downscale, 0), ("frame_start", c.frame_start, 0),
                                 ("max_frames", c.max_frames, 0), ("auto_max_width", c.auto_max_width, 1)):
            if value < low:
                raise DataError(c.data, name, f"must be >= {low}, got {value}")
        if not 0 < c.bd_factor <= 1:
            raise DataError(c.data, "bd_factor", f"must be in (0, 1], got {c.bd_factor}")
        if not c.world_far_scale >= 1:
            raise DataError(c.data, "world_far_scale", f"must be >= 1, got {c.world_far_scale}")
        if not all(a < b for a, b in zip(c.ndc_box_min, c.ndc_box_max)):
            raise DataError(c.data, "ndc_box_min/ndc_box_max", "min must be below max on every axis")
        if not c.test_cameras:
            raise DataError(c.data, "test_cameras", "name at least one test camera")

    def _cache_root(self) -> Path:
        root = Path(self.config.cache_root).expanduser() if self.config.cache_root else default_cache_root()
        data = Path(self.config.data).resolve()
        resolved = root.resolve()
        if resolved == data or data in resolved.parents:
            raise DataError(root, "cache_root", f"must lie outside the dataset folder {data} (it may be read-only, "
                                                "and caches do not belong to the data)")
        return resolved

    @functools.cached_property
    def _rig(self) -> _Rig:
        c, root = self.config, self.config.data
        if not root.is_dir():
            raise DataError(root, None, "dataset folder is missing")
        files = [p for p in list_confined(root, root, "videos", lambda name: bool(VIDEO_PATTERN.match(name)))
                 if p.is_file()]
        if not files:
            raise DataError(root, "videos", "holds no camNN.mp4 videos")
        names = [p.stem for p in files]
        # rows belong to the videos present (before dropping any): Neural 3D Video ships them that way
        pb_path = confined_path(root, c.poses_bounds_file, root, "poses_bounds_file")
        c2w, hwf, bounds = P.load_poses_bounds(pb_path, len(files), "camera video")
        drop = {_camera_name(n) for n in c.drop_cameras}
        test = [_camera_name(n) for n in c.test_cameras]
        for field, wanted in (("drop_cameras", drop), ("test_cameras", test)):
            unknown = sorted(set(wanted) - set(names))
            if unknown:
                raise DataError(root, field, f"no video named {', '.join(u + '.mp4' for u in unknown)} "
                                             f"(videos: {', '.join(names)})")
        if drop & set(test):
            raise DataError(root, "test_cameras", f"test camera(s) {sorted(drop & set(test))} are also dropped")
        keep = [i for i, n in enumerate(names) if n not in drop]
        if len(keep) == len(test):
            raise DataError(root, "drop_cameras", "no training camera is left")

        videos = [probe_video(files[i]) for i in keep]
        first = videos[0]
        for v in videos[1:]:
            if (v.width, v.height) != (first.width, first.height):
                raise DataError(v.path, "video", f"frames are {v.width}x{v.height} but {first.path.name} has "
                                                 f"{first.width}x{first.height}")
        rates = [v for v in videos if v.fps is not None]
        for v in rates[1:]:
            if abs(v.fps / rates[0].fps - 1) > 0.01:
                # frames are matched by index (frame i of every camera is time i / (count - 1)), so a camera at
                # another rate would pair other moments with the same time; a warning, not a refusal: the header's
                # rate can be wrong where the frames are not
                warnings.warn(f"{v.path}: {v.fps:g} fps but {rates[0].path.name} has {rates[0].fps:g}; frames are "
                              f"matched by index, so this camera's times are off unless its frames are the same "
                              f"moments", RunWarning, stacklevel=2)
        longest = max(videos, key=lambda v: v.frames)
        available = longest.frames - c.frame_start
        if available < 1:
            raise DataError(longest.path, "frame_start", f"frame_start {c.frame_start} is beyond its "
                                                         f"{longest.frames} frames")
        count = available if c.max_frames == 0 else min(c.max_frames, available)
        end = c.frame_start + count
        shortest = min(videos, key=lambda v: v.frames)
        if shortest.frames < end:
            # the frames every camera has are a valid run; say which option takes them
            common = shortest.frames - c.frame_start
            fix = (f" (--dataparser.max-frames {common} uses the {common} that every camera has)" if common >= 1
                   else "")
            raise DataError(shortest.path, f"frame {shortest.frames}",
                            f"video has {shortest.frames} frame{'s' if shortest.frames != 1 else ''} but "
                            f"{longest.path.name} has {longest.frames}; frames {c.frame_start}..{end - 1} are "
                            f"needed{fix}")

        factor = c.downscale or max(1, -(-first.width // c.auto_max_width))
        hw = (first.height // factor, first.width // factor)
        if min(hw) < 1:
            raise DataError(first.path, "downscale",
                            f"factor {factor} leaves no pixels of {first.width}x{first.height}")
        # hwf refers to the native videos; a pre-scaled copy scales the focal with it (as LLFF's images_N)
        k = np.asarray(keep)
        h_ref, w_ref, focal = hwf[k, 0], hwf[k, 1], hwf[k, 2]
        off = np.abs((first.width / w_ref) / (first.height / h_ref) - 1) > 0.02
        if np.any(off):
            j = int(np.flatnonzero(off)[0])  # the first row at fault, not row 0
            raise DataError(pb_path, f"row {int(k[j])} hwf", f"H x W {h_ref[j]:.4g}x{w_ref[j]:.4g} does not match "
                                                             f"the videos' aspect ({first.height}x{first.width})")
        s = hw[1] / w_ref
        intr = np.stack([focal * s, focal * s, np.full_like(s, hw[1] / 2), np.full_like(s, hw[0] / 2)], -1)
        P.check_scalable(c2w[k], bounds[k], c.bd_factor, lambda row: (pb_path, f"row {int(k[row])} near"))
        c2w_n, bounds_n, norm = P.normalize_forward_facing(c2w[k], bounds[k], c.bd_factor, recenter=True)
        cache_root = self._cache_root()
        meta = {"cameras": [names[i] for i in keep], "dropped": sorted(drop), "factor": factor,
                "frame_range": (c.frame_start, end), "cache_root": str(cache_root), "transform": norm.transform,
                "scale": norm.scale, "raw_bounds": bounds[k], "poses_bounds": str(pb_path)}
        return _Rig(videos=videos, c2w=c2w_n, intrinsics=intr, bounds=bounds_n, factor=factor, start=c.frame_start,
                    count=count, hw=hw, cache_root=cache_root, metadata=meta)

    def camera_names(self, split: Split) -> list[str]:
        """The cameras of a split (val = test), sorted by name."""
        test = {_camera_name(n) for n in self.config.test_cameras}
        names = [v.name for v in self._rig.videos]
        return [n for n in names if (n in test) == (split != "train")]

    def get_outputs(self, split: Split) -> DataparserOutputs:
        rig = self._rig
        names = [v.name for v in rig.videos]
        cams = [names.index(n) for n in self.camera_names(split)]
        t_count = rig.count
        idx = torch.tensor(cams).repeat_interleave(t_count)
        frame = torch.arange(t_count).repeat(len(cams))
        times = frame.float() / max(t_count - 1, 1)
        intr = torch.from_numpy(rig.intrinsics).float()[idx]
        h, w = rig.hw
        cameras = Cameras(
            c2w=torch.from_numpy(rig.c2w).float()[idx], fx=intr[:, 0], fy=intr[:, 1], cx=intr[:, 2], cy=intr[:, 3],
            width=torch.full((len(idx),), w, dtype=torch.int64), height=torch.full((len(idx),), h, dtype=torch.int64),
            times=times,
        )
        sources = [CameraFrames(rig.videos[i], rig.start, t_count, rig.factor, rig.cache_root) for i in cams]
        image_names = [f"{names[c]}/{rig.start + t:04d}" for c in cams for t in range(t_count)]
        near_z, far_z = P.world_depth_range(rig.bounds, self.config.world_far_scale)
        fx, fy, cx, cy = (rig.intrinsics[:, i] for i in range(4))
        box = P.frustum_box(rig.c2w, fx, fy, cx, cy, w, h, near_z, far_z)
        # the split's cameras' normalised depth bounds: the hierarchical sampler measures the rig's spacing with them
        meta = dict(rig.metadata, split_cameras=[names[c] for c in cams], camera_bounds=rig.bounds[cams].tolist(),
                    frame_caches=[str(s.path) for s in sources],
                    world_box=P.world_box_note(near_z, far_z, self.config.world_far_scale))
        return DataparserOutputs(
            images=VideoFrameSource(sources),
            cameras=cameras,
            image_names=image_names,
            scene_box=torch.from_numpy(box).float(),
            near=near_z,
            far=far_z * P.max_ray_length_factor(fx, fy, cx, cy, w, h),
            has_alpha=False,
            forward_facing=True,
            family="plenoptic",
            split=split,
            ndc_focal=float(rig.intrinsics[0, 0]),
            ndc_box=torch.tensor([self.config.ndc_box_min, self.config.ndc_box_max], dtype=torch.float32),
            metadata=meta,
            source=Path(rig.metadata["poses_bounds"]),
            field_names=P.POSE_FIELDS,
        )


def detect(folder: Path) -> bool:
    """A Plenoptic folder holds camNN.mp4 videos and a poses_bounds.npy."""
    folder = Path(folder)
    if not (folder / "poses_bounds.npy").is_file():
        return False
    return any(VIDEO_PATTERN.match(p.name) for p in folder.iterdir() if p.is_file())


def near_miss(folder: Path) -> str | None:
    """camNN.mp4 videos without the poses_bounds.npy that places them."""
    folder = Path(folder)
    videos = sorted(p.name for p in folder.iterdir() if p.is_file() and VIDEO_PATTERN.match(p.name))
    if videos and not (folder / "poses_bounds.npy").is_file():
        return f"{len(videos)} camNN.mp4 video(s) but no poses_bounds.npy"
    return None


plenoptic_dataparser = DataParserSpecification(
    config=PlenopticDataParserConfig,
    description="Plenoptic / Neural 3D Video (camNN.mp4 + poses_bounds.npy): uint8 memmap frame cache, NDC rays",
    detect=detect,
    priority=30,
    near_miss=near_miss,
)
