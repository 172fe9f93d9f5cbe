"""LLFF forward-facing captures: ``images/`` (or ``images_N/``) plus a COLMAP model or ``poses_bounds.npy``.

Layout (Mildenhall et al., LLFF; NeRF's ``load_llff.py``)::

    <scene>/images/*.{png,jpg}   full resolution, sorted by file name
    <scene>/images_N/            the same images downscaled N x (ImageMagick; may be PNG where images/ is JPG)
    <scene>/sparse/0/            COLMAP model: cameras, images, points3D (.bin or .txt; COLMAP >= 3.12 adds rigs
                                 and frames), world-to-camera poses in OpenCV axes
    <scene>/poses_bounds.npy     N x 17: [down, right, backwards, t, (H, W, f)] row-major + near, far per image

Pose sources (``pose_source``): ``colmap`` reads the model with pycolmap; intrinsics and distortion come from its
cameras and the near/far bounds from the 0.1 / 99.9 depth percentiles of the points each image observes (as
``imgs2poses.py`` computes them). ``poses_bounds`` reads the LLFF array (principal point at the image centre,
fx = fy, no distortion). ``auto`` uses the COLMAP model when ``sparse/0`` exists, else ``poses_bounds.npy``; a
present but broken model is an error, never a silent fallback.

Both routes then apply NeRF's preprocessing (bd_factor 0.75 scaling, recentring on the average pose) and the
``llffhold = 8`` split (images 0, 8, 16, ... of the sorted list are the test set). The scene is forward-facing:
NDC rays (near plane 1) by default, with TensoRF's LLFF NDC box; with NDC off the world-space box holds every
camera frustum between the depth bounds.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from darenerf_plugin.configs.base import builds
from darenerf_plugin.data import poses as P
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.dataparser import DataParser, DataParserConfig, DataparserOutputs, Split
from darenerf_plugin.data.image_files import IMAGE_SUFFIXES
from darenerf_plugin.data.images import ImageFileSource
from darenerf_plugin.data.validate import common_image_header, image_header
from darenerf_plugin.errors import DataError, RunWarning
from darenerf_plugin.registry import DataParserSpecification
from darenerf_plugin.utils.io import confined_path, list_confined

# COLMAP camera models we can represent: name -> (parameter names). Distortion maps onto OpenCV (k1, k2, p1, p2),
# which the ray generator inverts (kernels/rays.py: undistort_points).
SUPPORTED_MODELS = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fx", "fy", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"),
}


@dataclasses.dataclass
class LLFFDataParserConfig(DataParserConfig):
    """LLFF forward-facing capture (COLMAP model or poses_bounds.npy)."""

    # a saved config without world_far_scale was trained when the box ended at the far bound
    SAVED_BEFORE_DEFAULTS = {"world_far_scale": 1.0}

    pose_source: Literal["auto", "colmap", "poses_bounds"] = "auto"
    """Where poses come from: auto = the COLMAP model when its folder exists, else poses_bounds.npy."""
    colmap_model: str = "sparse/0"
    """COLMAP model folder, relative to the dataset folder."""
    poses_bounds_file: str = "poses_bounds.npy"
    """LLFF pose array, relative to the dataset folder."""
    downscale: int = 0
    """Integer downscaling factor. NeRF's LLFF configs use 4 (1008x756) or 8 (504x378). 0 = auto: the protocol's
    width of about 504 pixels (NeRF / TensoRF / DaReNeRF train LLFF at 1/8 of the 4032-wide originals) when the
    images are at least twice that wide, else full size."""
    use_downscaled_folder: bool = True
    """With downscale N > 1, read images_N/ when it exists (as NeRF does) instead of area-resizing images/ on load."""
    holdout_every: int = 8
    """Every N-th image of the sorted list (0, N, 2N, ...) is a test image (NeRF's llffhold = 8). 0 = the image
    closest to the average pose is the only test image (NeRF without llffhold)."""
    bd_factor: float = 0.75
    """Scale the scene so the nearest depth becomes 1 / bd_factor (NeRF, HexPlane: 0.75; K-Planes LLFF: 0.89)."""
    world_far_scale: float = P.WORLD_FAR_SCALE
    """World-space rays only (NDC off): multiplier on the far depth bound for the scene box and the rays' far
    distance. At 1 the farthest surface the bounds record lies on the box's far face; above 1 it lies inside."""
    recenter: bool = True
    """Recentre the world on the average camera pose (NeRF's recenter_poses; NDC needs it)."""
    depth_percentiles: tuple[float, float] = (0.1, 99.9)
    """COLMAP route: per-image near/far = these percentiles of the observed points' depths (imgs2poses.py)."""
    ndc_box_min: tuple[float, float, float] = (-1.5, -1.67, -1.0)
    """Scene box minimum in NDC units (TensoRF's LLFF box)."""
    ndc_box_max: tuple[float, float, float] = (1.5, 1.67, 1.0)
    """Scene box maximum in NDC units."""


@dataclasses.dataclass(frozen=True)
class _Scene:
    """Everything parsed once per parser (both splits use it)."""

    files: list[Path]
    fields: list[str]
    c2w: np.ndarray  # (N, 3, 4) normalised OpenGL
    intrinsics: np.ndarray  # (N, 4) fx, fy, cx, cy at the training resolution
    distortion: np.ndarray | None  # (N, 4) or None
    bounds: np.ndarray  # (N, 2) normalised near/far z-depths
    hw: tuple[int, int]
    channels: int
    resize: int  # area factor applied on load (1 when images_N/ is read)
    metadata: dict


PROTOCOL_WIDTH = 504
"""LLFF training width of NeRF's and TensoRF's configs (4032 / 8)."""


def _list_images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DataError(folder, "images", "image folder is missing")
    files = [p for p in list_confined(folder.parent, folder, "images",
                                      lambda name: Path(name).suffix.lower() in IMAGE_SUFFIXES) if p.is_file()]
    if not files:
        raise DataError(folder, "images", f"holds no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


@builds(LLFFDataParserConfig)
class LLFFDataParser(DataParser):
    config: LLFFDataParserConfig

    def __init__(self, config: LLFFDataParserConfig):
        super().__init__(config)
        c = config
        if c.downscale < 0:
            raise DataError(c.data, "downscale", f"must be >= 1 (or 0 = auto), got {c.downscale}")
        if c.holdout_every < 0:
            raise DataError(c.data, "holdout_every", f"must be >= 0, got {c.holdout_every}")
        if not 0 < c.bd_factor <= 1:
            raise DataError(c.data, "bd_factor", f"must be in (0, 1], got {c.bd_factor}")
        if not c.world_far_scale >= 1:
            raise DataError(c.data, "world_far_scale", f"must be >= 1, got {c.world_far_scale}")
        lo, hi = c.depth_percentiles
        if not 0 <= lo < hi <= 100:
            raise DataError(c.data, "depth_percentiles", f"need 0 <= low < high <= 100, got {c.depth_percentiles}")
        if not all(a < b for a, b in zip(c.ndc_box_min, c.ndc_box_max)):
            raise DataError(c.data, "ndc_box_min/ndc_box_max", "min must be below max on every axis")

    # --------------------------------------------------------------------------------------------- folders
    def _image_folder(self) -> tuple[Path, int, int]:
        """The folder to read, the area factor still to apply on load, and the factor by which the folder's images
        are smaller than the ones the cameras were computed on (N for LLFF's ``images_N/``, 1 for ``images/``)."""
        root, n = self.config.data, self.config.downscale
        if n == 0:
            n = self._auto_factor()
        if n > 1 and self.config.use_downscaled_folder and (root / f"images_{n}").is_dir():
            return root / f"images_{n}", 1, n
        return root / "images", n, 1

    def _auto_factor(self) -> int:
        """The protocol factor for ``downscale = 0`` (see the field), from the first image's header."""
        first = _list_images(self.config.data / "images")[0]
        w0, h0, _ = image_header(first, f"images/{first.name}")
        factor = max(1, round(w0 / PROTOCOL_WIDTH)) if w0 >= 2 * PROTOCOL_WIDTH else 1
        self.resolution_note = (f"downscale auto: {factor} ({w0}x{h0} -> {w0 // factor}x{h0 // factor}, the LLFF "
                                f"protocol's ~{PROTOCOL_WIDTH}-pixel width)" if factor > 1 else
                                f"downscale auto: 1 ({w0}x{h0} is not above twice the protocol's {PROTOCOL_WIDTH})")
        return factor

    def _source(self) -> str:
        mode = self.config.pose_source
        if mode != "auto":
            return mode
        model = confined_path(self.config.data, self.config.colmap_model, self.config.data, "colmap_model")
        return "colmap" if model.is_dir() else "poses_bounds"

    # --------------------------------------------------------------------------------------------- parsing
    @functools.cached_property
    def _scene(self) -> _Scene:
        folder, resize, folder_factor = self._image_folder()
        source = self._source()
        if source == "colmap":
            files, c2w, intr, dist, bounds, meta = self._from_colmap(folder)
        else:
            files, c2w, intr, dist, bounds, meta = self._from_poses_bounds(folder)
        fields = [f"{folder.name}/{f.name}" for f in files]
        w0, h0, channels = common_image_header(files, fields)
        hw = (h0 // resize, w0 // resize)
        if min(hw) < 1:
            raise DataError(files[0], "downscale", f"factor {resize} leaves no pixels of a {w0}x{h0} image")
        # intrinsics arrive in pixels of their own reference size (intr[:, 4:6] = width, height): rescale to the
        # training resolution (a COLMAP principal point uses the same pixel-corner origin as our rays)
        sx, sy = hw[1] / intr[:, 4], hw[0] / intr[:, 5]
        if np.any(np.abs(sx / sy - 1) > 0.02):
            i = int(np.argmax(np.abs(sx / sy - 1)))
            camera = f"{meta['poses_bounds']} row {i} hwf" if source == "poses_bounds" else "its COLMAP camera"
            raise DataError(files[i], fields[i], f"image aspect {w0}x{h0} does not match {camera} "
                                                 f"({intr[i, 4]:.4g}x{intr[i, 5]:.4g})")
        _warn_unexpected_scale(files, fields, w0 / intr[:, 4], folder_factor, intr, folder.name)
        intrinsics = np.stack([intr[:, 0] * sx, intr[:, 1] * sy, intr[:, 2] * sx, intr[:, 3] * sy], -1)
        P.check_scalable(c2w, bounds, self.config.bd_factor,
                         lambda row: (Path(meta["poses_bounds"]), f"row {row} near") if source == "poses_bounds"
                         else (Path(meta["colmap_model"]), f"{fields[row]} near depth"))
        c2w_n, bounds_n, norm = P.normalize_forward_facing(c2w, bounds, self.config.bd_factor, self.config.recenter)
        meta.update(pose_source=source, image_folder=str(folder), resize_on_load=resize,
                    transform=norm.transform, scale=norm.scale, raw_bounds=bounds,
                    render_poses=P.spiral_path(c2w_n, bounds_n, bd_factor=self.config.bd_factor))
        return _Scene(files=files, fields=fields, c2w=c2w_n, intrinsics=intrinsics, distortion=dist, bounds=bounds_n,
                      hw=hw, channels=channels, resize=resize, metadata=meta)

    def _from_poses_bounds(self, folder: Path):
        root = self.config.data
        path = confined_path(root, self.config.poses_bounds_file, root, "poses_bounds_file")
        files = _list_images(folder)
        c2w, hwf, bounds = P.load_poses_bounds(path, len(files))
        # hwf describes the full-resolution images; fx = fy = f, principal point at the centre (NeRF / LLFF)
        h, w, f = hwf[:, 0], hwf[:, 1], hwf[:, 2]
        intr = np.stack([f, f, w / 2, h / 2, w, h], -1)
        return files, c2w, intr, None, bounds, {"poses_bounds": str(path)}

    def _from_colmap(self, folder: Path):
        from darenerf_plugin.data.colmap import read_colmap_model

        root = self.config.data
        model_dir = confined_path(root, self.config.colmap_model, root, "colmap_model")
        model = read_colmap_model(model_dir)
        if not model.names:
            raise DataError(model.images_file, "images", "the model has no registered images")
        available = _list_images(folder)
        by_name = {p.name: p for p in available}
        by_stem: dict[str, list[Path]] = {}
        for p in available:
            by_stem.setdefault(p.stem, []).append(p)
        order = sorted(range(len(model.names)), key=lambda i: model.names[i])
        files, idx = [], []
        for i in order:
            name = model.names[i]
            field = f"images[{model.image_ids[i]}].name"
            file = confined_path(folder, name, model.images_file, field)
            if not file.is_file():
                # images_N/ made by LLFF's mogrify holds the same stems as PNG where images/ holds JPG
                stem = by_stem.get(Path(name).stem, [])
                if folder.name != "images" and len(stem) == 1 and by_name.get(name) is None:
                    file = stem[0]
                else:
                    raise DataError(model.images_file, field, f"image {name!r} is not in {folder}")
            files.append(file)
            idx.append(i)
        idx_a = np.array(idx)
        lo, hi = self.config.depth_percentiles
        bounds = P.depth_percentile_bounds(model.points, model.c2w[idx_a], [model.visible[i] for i in idx], lo, hi)
        missing = np.isnan(bounds[:, 0])
        if missing.all():
            raise DataError(model.points_file, "points3D", "no registered image observes any 3D point "
                                                           "(near/far bounds cannot be computed)")
        if missing.any():  # imgs2poses would fail here; use the capture's overall range for those images
            bounds[missing] = np.nanmin(bounds[:, 0]), np.nanmax(bounds[:, 1])
        if np.any(bounds[:, 0] <= 0):
            i = int(np.argmin(bounds[:, 0]))
            raise DataError(model.points_file, "points3D", f"points behind camera {model.names[idx[i]]!r} "
                                                           f"(near depth {bounds[i, 0]:.3g}); is the model valid?")
        dist = model.distortion[idx_a]
        meta = {"colmap_model": str(model_dir), "camera_models": sorted(set(model.camera_models)),
                "unregistered": model.unregistered,
                "not_in_model": sorted(set(p.name for p in available) - set(f.name for f in files))}
        return files, model.c2w[idx_a], model.intrinsics[idx_a], (dist if np.any(dist != 0) else None), bounds, meta

    # --------------------------------------------------------------------------------------------- outputs
    def split_indices(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(train, test) indices into the sorted image list."""
        k = self.config.holdout_every
        if k > 0:
            test = np.arange(0, n, k)
        else:  # NeRF without llffhold: the view closest to the average pose
            centres = self._scene.c2w[:, :, 3]
            test = np.array([int(np.argmin(np.linalg.norm(centres - centres.mean(0), axis=1)))])
        train = np.setdiff1d(np.arange(n), test)
        if len(train) == 0:
            raise DataError(self.config.data, "holdout_every", f"leaves no training image among {n}")
        return train, test

    def get_outputs(self, split: Split) -> DataparserOutputs:
        s = self._scene
        n = len(s.files)
        train, test = self.split_indices(n)
        idx = train if split == "train" else test
        h, w = s.hw
        intr = torch.from_numpy(s.intrinsics[idx]).float()
        cameras = Cameras(
            c2w=torch.from_numpy(s.c2w[idx]).float(), fx=intr[:, 0], fy=intr[:, 1], cx=intr[:, 2], cy=intr[:, 3],
            width=torch.full((len(idx),), w, dtype=torch.int64), height=torch.full((len(idx),), h, dtype=torch.int64),
            distortion=None if s.distortion is None else torch.from_numpy(s.distortion[idx]).float(),
        )
        # world-space bounds (used only with NDC off): NeRF's near = 0.9 min(bounds), far = max(bounds) are z-depths;
        # our rays have unit directions, so the far ray distance is stretched for the image corners
        near_z, far_z = P.world_depth_range(s.bounds, self.config.world_far_scale)
        fx, fy, cx, cy = (s.intrinsics[:, i] for i in range(4))
        box = P.frustum_box(s.c2w, fx, fy, cx, cy, w, h, near_z, far_z)
        far = far_z * P.max_ray_length_factor(fx, fy, cx, cy, w, h)
        meta = dict(s.metadata, split_indices=idx, bounds=s.bounds[idx],
                    world_box=P.world_box_note(near_z, far_z, self.config.world_far_scale))
        if getattr(self, "resolution_note", None):
            meta["resolution"] = self.resolution_note
        return DataparserOutputs(
            images=ImageFileSource([s.files[i] for i in idx], [s.fields[i] for i in idx], hw=s.hw,
                                   channels=s.channels, downscale=s.resize),
            cameras=cameras,
            image_names=[s.files[i].name for i in idx],
            scene_box=torch.from_numpy(box).float(),
            near=near_z,
            far=far,
            has_alpha=s.channels == 4,
            forward_facing=True,
            family="llff",
            split=split,
            # NeRF's NDC warp uses the one focal of the training resolution (LLFF captures share one camera)
            ndc_focal=float(s.intrinsics[0, 0]),
            ndc_box=torch.tensor([self.config.ndc_box_min, self.config.ndc_box_max], dtype=torch.float32),
            metadata=meta,
            source=Path(meta.get("poses_bounds") or meta.get("colmap_model") or self.config.data),
            field_names=P.POSE_FIELDS,
        )


def detect(folder: Path) -> bool:
    """An LLFF folder holds images/ and either poses_bounds.npy or a COLMAP model in sparse/0."""
    folder = Path(folder)
    if not (folder / "images").is_dir():
        return False
    model = folder / "sparse" / "0"
    return (folder / "poses_bounds.npy").is_file() or any((model / f"cameras.{e}").is_file() for e in ("bin", "txt"))


def near_miss(folder: Path) -> str | None:
    """An images/ folder without poses: neither poses_bounds.npy nor a COLMAP model."""
    folder = Path(folder)
    if (folder / "images").is_dir() and not detect(folder):
        return "images/ but neither poses_bounds.npy nor a COLMAP model in sparse/0 (darenerf-process makes one)"
    return None


llff_dataparser = DataParserSpecification(
    config=LLFFDataParserConfig,
    description="LLFF forward-facing captures (images/ + COLMAP sparse/0 or poses_bounds.npy), NDC rays",
    detect=detect,
    priority=20,
    near_miss=near_miss,
)


def _warn_unexpected_scale(files: list[Path], fields: list[str], scale: np.ndarray, folder_factor: int,
                           intr: np.ndarray, folder: str) -> None:
    """Warn (once) when an image is not the size its camera expects in its folder: the intrinsics are then scaled
    to the image, which is right for a copy resized by hand and wrong for a camera written for other images, and
    only the user knows which."""
    off = np.abs(scale * folder_factor - 1) > 0.02
    if not np.any(off):
        return
    i = int(np.flatnonzero(off)[0])
    w, h = intr[i, 4], intr[i, 5]
    expect = f"{w / folder_factor:.0f}x{h / folder_factor:.0f}"
    warnings.warn(f"{files[i]} [{fields[i]}]: {sum(off)} image(s) of another size than their camera expects in "
                  f"{folder}/ (camera {w:.0f}x{h:.0f}, so {expect} here); their intrinsics are scaled by "
                  f"{scale[i]:.3g} to the images", RunWarning, stacklevel=3)
