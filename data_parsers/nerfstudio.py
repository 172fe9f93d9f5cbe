"""nerfstudio's own dataset format: one ``transforms.json`` (what ``ns-process-data`` and ``darenerf-process`` write).

Format (nerfstudio ``nerfstudio_dataparser.py``, v1.1.5)::

    {"camera_model": "OPENCV", "fl_x": .., "fl_y": .., "cx": .., "cy": .., "w": .., "h": ..,
     "k1": .., "k2": .., "p1": .., "p2": ..,                 # any of these may instead sit on every frame
     "applied_transform": 3x4, "ply_file_path": "sparse_pc.ply",
     "train_filenames": [...], "val_filenames": [...], "test_filenames": [...],     # optional split lists
     "frames": [{"file_path": "images/frame_00001.png", "transform_matrix": 4x4, "mask_path"?: ..,
                 "time"?: t}, ...]}

``transform_matrix`` is camera-to-world in OpenGL camera axes; intrinsics are pixels of the full-resolution images.
``time`` (in [0, 1], on every frame or none) is our extension for dynamic captures (D-NeRF's per-frame key).

What we do as nerfstudio does: frames sorted by image path; the cameras oriented, centred and scaled
(``orientation_method`` / ``center_method`` / ``auto_scale_poses``, nerfstudio's defaults), so camera paths saved
by nerfstudio's viewer for this data are in our world too; downscaled ``images_N/`` folders picked by nerfstudio's
rule; split lists or the 0.9 fraction rule; masks (0 = pixel not trained on). What nerfstudio leaves to its
unbounded models and we must decide, the scene box (our grids are bounded): from ``aabb_scale`` (instant-ngp's box,
which the NeRF-synthetic convention fills exactly) when the file has one, else from the sparse point cloud of
``ply_file_path``, else nerfstudio's ``[-scene_scale, scene_scale]^3``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from darenerf_plugin.configs.base import builds
from darenerf_plugin.data import orient
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.dataparser import DataParser, DataParserConfig, DataparserOutputs, Split
from darenerf_plugin.data.images import ImageFileSource
from darenerf_plugin.data.ply import read_ply_points
from darenerf_plugin.data.validate import check_rigid, check_unique_images, common_image_header
from darenerf_plugin.data.validate import read_json_object as _load_json
from darenerf_plugin.data_parsers.blender import _finite_number
from darenerf_plugin.errors import DataError, RunWarning
from darenerf_plugin.registry import DataParserSpecification
from darenerf_plugin.data.frame_list import frame_entries
from darenerf_plugin.utils.io import confined_path

INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
# camera models nerfstudio maps to its perspective camera (radial-tangential distortion) or to its fisheye camera
PERSPECTIVE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")
FISHEYE_MODELS = ("OPENCV_FISHEYE",)
MAX_AUTO_RESOLUTION = 1600  # nerfstudio's auto-downscale target (longest side)


@dataclasses.dataclass
class NerfstudioDataParserConfig(DataParserConfig):
    """nerfstudio transforms.json dataset (ns-process-data / darenerf-process output)."""

    transforms_file: str = "transforms.json"
    """The transforms file, relative to the dataset folder."""
    downscale: int = 0
    """Integer downscaling factor; 0 = nerfstudio's rule (halve while the longest side exceeds 1600 px and an
    images_<2d>/ folder exists). With d > 1, images_d/ (and masks_d/) are read when present, else images are
    area-resized on load."""
    orientation_method: orient.Orientation = "up"
    """How the world is rotated (nerfstudio's orientation_method): up = mean camera up onto +z; vertical, pca, none."""
    center_method: orient.Centre = "poses"
    """Where the world origin goes (nerfstudio's center_method): mean camera centre, focus of the optical axes, none."""
    auto_scale_poses: bool = True
    """Scale the cameras into [-1, 1]^3 (nerfstudio's auto_scale_poses)."""
    scale_factor: float = 1.0
    """Extra scale applied after the automatic one (nerfstudio's scale_factor)."""
    scene_box: Literal["auto", "aabb-scale", "points", "scene-scale"] = "auto"
    """Scene box: auto = aabb-scale when the file has aabb_scale, else points when it has ply_file_path, else
    scene-scale. aabb-scale: instant-ngp's box (centre (0.5 - offset) / scale, half size aabb_scale / (2 scale) in
    the file's world, scale 0.33 and offset 0.5 unless the file sets them); points: the point-cloud percentiles
    below, padded; scene-scale: [-scene_scale, scene_scale]^3 in the normalised world (nerfstudio's box)."""
    scene_scale: float = 1.0
    """Half size of the scene-scale box (nerfstudio's scene_scale)."""
    points_percentiles: tuple[float, float] = (1.0, 99.0)
    """points box: per-axis percentiles of the sparse points (outliers of structure-from-motion left out)."""
    box_padding: float = 0.1
    """points box: padding on each side, as a fraction of its size."""
    near: float = 0.05
    """Near bound along the ray (normalised world units; nerfacto's near plane). Rays are clipped to the box too."""
    far: float = 1000.0
    """Far bound along the ray (nerfacto's far plane)."""
    train_split_fraction: float = 0.9
    """Without split lists: fraction of frames that train (nerfstudio's fraction rule: evenly spaced indices)."""


@dataclasses.dataclass(frozen=True)
class _Frames:
    files: list[Path]
    fields: list[str]
    frames: list[int]  # each camera's index in the file's frames list (the cameras are sorted by image path)
    masks: list[Path] | None
    c2w: np.ndarray  # (N, 3, 4) normalised
    intrinsics: np.ndarray  # (N, 6) fx fy cx cy w h at the loaded resolution
    distortion: np.ndarray | None  # (N, 4)
    fisheye: bool
    times: np.ndarray | None
    hw: tuple[int, int]
    channels: int
    resize: int
    box: np.ndarray
    box_rule: str
    transform: np.ndarray  # (3, 4) orient/centre applied to the file's poses
    scale: float


def _frame_value(meta: dict, frame: dict, key: str, path: Path, where: str, default: float | None = None) -> float:
    if key in meta:
        return _finite_number(meta[key], path, key)
    if key in frame:
        return _finite_number(frame[key], path, f"{where}.{key}")
    if default is not None:
        return default
    raise DataError(path, f"{where}.{key}", "missing (needed at the top level or on every frame)")


@builds(NerfstudioDataParserConfig)
class NerfstudioDataParser(DataParser):
    config: NerfstudioDataParserConfig

    def __init__(self, config: NerfstudioDataParserConfig):
        super().__init__(config)
        c = config
        if c.downscale < 0:
            raise DataError(c.data, "downscale", f"must be >= 0 (0 = automatic), got {c.downscale}")
        if not c.far > c.near >= 0:
            raise DataError(c.data, "near/far", f"need 0 <= near < far, got {c.near}, {c.far}")
        if not 0 < c.train_split_fraction <= 1:
            raise DataError(c.data, "train_split_fraction", f"must be in (0, 1], got {c.train_split_fraction}")
        if not c.scene_scale > 0 or not c.scale_factor > 0:
            raise DataError(c.data, "scene_scale/scale_factor", "must be positive")

    @property
    def transforms_path(self) -> Path:
        return confined_path(self.config.data, self.config.transforms_file, self.config.data, "transforms_file")

    @functools.cached_property
    def _meta(self) -> dict:
        return _load_json(self.transforms_path)

    # --------------------------------------------------------------------------------------------- parsing
    def _downscale(self, first: Path, w: int, h: int) -> int:
        if self.config.downscale > 0:
            return self.config.downscale
        d = 1
        while max(w, h) / d > MAX_AUTO_RESOLUTION and (self.config.data / f"images_{2 * d}" / first.name).is_file():
            d *= 2
        return d

    @functools.cached_property
    def _frames(self) -> _Frames:
        root, path, meta = self.config.data, self.transforms_path, self._meta
        listed = frame_entries(meta, path)
        model = meta.get("camera_model", "OPENCV")
        if model not in PERSPECTIVE_MODELS + FISHEYE_MODELS:
            raise DataError(path, "camera_model", f"unsupported camera model {model!r}; supported: "
                                                  f"{', '.join(PERSPECTIVE_MODELS + FISHEYE_MODELS)}")
        fisheye = model in FISHEYE_MODELS
        entries = []
        for i, frame, rel in listed:
            file = confined_path(root, rel, path, f"frames[{i}].file_path")
            entries.append((file, i, frame))

        has_mask = ["mask_path" in f for _, _, f in entries]
        if any(has_mask) and not all(has_mask):
            i = entries[has_mask.index(False)][1]
            raise DataError(path, f"frames[{i}].mask_path", "missing while other frames have one")
        has_time = ["time" in f for _, _, f in entries]
        if any(has_time) and not all(has_time):
            i = entries[has_time.index(False)][1]
            raise DataError(path, f"frames[{i}].time", "missing while other frames have a time")

        _warn_shadowed_frame_values(meta, entries, path)
        c2ws, intr, dist, times, files, fields, masks = [], [], [], [], [], [], []
        for file, i, frame in entries:
            where = f"frames[{i}]"
            m = np.asarray(_matrix(frame.get("transform_matrix"), path, f"{where}.transform_matrix"))
            check_rigid(m, path, f"{where}.transform_matrix")
            c2ws.append(m[:3, :4])
            vals = [_frame_value(meta, frame, k, path, where) for k in INTRINSIC_KEYS]
            if vals[0] <= 0 or vals[1] <= 0:
                raise DataError(path, f"{where}.fl_x/fl_y", f"focal lengths must be positive, got {vals[:2]}")
            if vals[4] < 1 or vals[5] < 1 or vals[4] != int(vals[4]) or vals[5] != int(vals[5]):
                raise DataError(path, f"{where}.w/h", f"image size must be positive integers, got {vals[4:]}")
            intr.append(vals)
            k = {key: _frame_value(meta, frame, key, path, where, default=0.0) for key in DISTORTION_KEYS}
            if fisheye:
                if k["p1"] or k["p2"]:
                    raise DataError(path, f"{where}.p1/p2", "OPENCV_FISHEYE has no tangential terms")
                dist.append((k["k1"], k["k2"], k["k3"], k["k4"]))
            else:
                for extra in ("k3", "k4"):
                    if k[extra]:
                        raise DataError(path, f"{where}.{extra}", f"{extra} is not supported for perspective "
                                                                  "cameras (k1, k2, p1, p2 are)")
                dist.append((k["k1"], k["k2"], k["p1"], k["p2"]))
            if "time" in frame:
                t = _finite_number(frame["time"], path, f"{where}.time")
                if not 0.0 <= t <= 1.0:
                    raise DataError(path, f"{where}.time", f"must be in [0, 1], got {t}")
                times.append(t)
            if not file.is_file():
                raise DataError(file, f"{path.name} {where}.file_path", "image file is missing")
            files.append(file)
            fields.append(f"{path.name} {where}")
            if "mask_path" in frame:
                mrel = frame["mask_path"]
                if not isinstance(mrel, str) or not mrel:
                    raise DataError(path, f"{where}.mask_path", "not a string")
                masks.append(confined_path(root, mrel, path, f"{where}.mask_path"))

        frames = [i for _, i, _ in entries]
        check_unique_images(files, frames, c2ws, path)
        # nerfstudio orders frames by image path (validation above ran in the file's order, for the messages)
        order = sorted(range(len(files)), key=lambda j: str(files[j]))
        files, fields, frames = [files[j] for j in order], [fields[j] for j in order], [frames[j] for j in order]
        masks = [masks[j] for j in order] if masks else masks
        c2ws, intr, dist = [c2ws[j] for j in order], [intr[j] for j in order], [dist[j] for j in order]
        times = [times[j] for j in order] if times else times
        intr_a = np.array(intr, dtype=np.float64)
        w0, h0 = int(intr_a[0, 4]), int(intr_a[0, 5])
        if np.any(intr_a[:, 4] != w0) or np.any(intr_a[:, 5] != h0):
            i = int(np.flatnonzero((intr_a[:, 4] != w0) | (intr_a[:, 5] != h0))[0])
            raise DataError(path, f"{fields[i].split(' ', 1)[1]}.w/h", "all frames must share one image size here "
                                                                       f"({w0}x{h0} first)")
        d = self._downscale(files[0], w0, h0)
        resize = d
        if d > 1 and all((root / f"images_{d}" / f.name).is_file() for f in files):
            files = [root / f"images_{d}" / f.name for f in files]
            if masks and all((root / f"masks_{d}" / m.name).is_file() for m in masks):
                masks = [root / f"masks_{d}" / m.name for m in masks]
            resize = 1
        wi, hi, channels = common_image_header(files, fields)
        hw = (hi // resize, wi // resize)
        if min(hw) < 1:
            raise DataError(files[0], "downscale", f"factor {d} leaves no pixels of a {wi}x{hi} image")
        sx, sy = hw[1] / w0, hw[0] / h0
        if abs(sx / sy - 1) > 0.02:
            raise DataError(files[0], fields[0], f"image aspect {wi}x{hi} does not match w, h = {w0}x{h0}")
        intrinsics = np.stack([intr_a[:, 0] * sx, intr_a[:, 1] * sy, intr_a[:, 2] * sx, intr_a[:, 3] * sy,
                               np.full(len(files), hw[1]), np.full(len(files), hw[0])], -1)

        raw = np.stack(c2ws)
        c2w, transform = orient.orient_and_centre(raw, self.config.orientation_method, self.config.center_method)
        scale = orient.auto_scale(c2w) if self.config.auto_scale_poses else 1.0
        # on the poses as written (float64): centring in float32 would round the others onto one point
        outlier = _outlier_camera(raw) if self.config.auto_scale_poses else None
        scale *= self.config.scale_factor
        c2w[:, :, 3] *= scale
        box, rule = self._box(transform, scale)
        if outlier is not None:
            far, ratio, median = outlier
            where = f"{fields[far].split(' ', 1)[-1]}.transform_matrix"
            said = (f"this camera is {ratio:.3g}x farther from the cameras' median position than the median camera; "
                    "the auto scale fits the cameras to it")
            box32 = box.astype(np.float32)
            if not np.all(np.isfinite(box32)) or not np.all(box32[1] > box32[0]):
                # the box the rest of the pipeline would refuse, named by its cause rather than by aabb_scale
                raise DataError(path, where, f"{said}, which shrinks the scene box to nothing (a wrong pose? "
                                             "--dataparser.no-auto-scale-poses keeps the file's scale)")
            warnings.warn(f"{path} [{where}]: {said}, so the others lie within about {median * scale:.2g} of each "
                          "other in the [-1, 1] box (a wrong pose?)", RunWarning, stacklevel=2)
        distortion = np.array(dist, dtype=np.float64)
        return _Frames(files=files, fields=fields, frames=frames, masks=masks or None, c2w=c2w,
                       intrinsics=intrinsics, distortion=distortion if np.any(distortion != 0) or fisheye else None,
                       fisheye=fisheye, times=np.array(times) if times else None, hw=hw, channels=channels,
                       resize=resize, box=box, box_rule=rule, transform=transform, scale=scale)

    def _box_mode(self) -> str:
        """The scene-box rule --dataparser.scene-box picks (auto: by what the file holds)."""
        mode, meta = self.config.scene_box, self._meta
        if mode != "auto":
            return mode
        return "aabb-scale" if "aabb_scale" in meta else "points" if "ply_file_path" in meta else "scene-scale"

    def _box(self, transform: np.ndarray, scale: float) -> tuple[np.ndarray, str]:
        """The scene box in the normalised world, and the rule that gave it."""
        meta, path, mode = self._meta, self.transforms_path, self._box_mode()
        to_world = lambda p: (p @ transform[:, :3].T + transform[:, 3]) * scale  # noqa: E731
        if mode == "aabb-scale":
            a = _finite_number(meta.get("aabb_scale", 1), path, "aabb_scale")
            ngp_scale = _finite_number(meta.get("scale", 0.33), path, "scale")
            offset = meta.get("offset", [0.5, 0.5, 0.5])
            off = np.asarray(_matrix(offset, path, "offset"), dtype=np.float64).reshape(-1)
            if a <= 0 or ngp_scale <= 0 or off.shape != (3,):
                raise DataError(path, "aabb_scale/scale/offset", "need aabb_scale > 0, scale > 0, offset of 3")
            # instant-ngp maps file coordinates to its unit cube as ngp[(i + 1) % 3] = file[i] * scale + offset
            # (nerf_matrix_to_ngp cycles the axes); its box is [0.5 - a/2, 0.5 + a/2]^3 there
            centre = np.array([(0.5 - off[(i + 1) % 3]) / ngp_scale for i in range(3)])
            half = a / (2 * ngp_scale)
            corners = centre + half * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            pts = to_world(corners)
            return np.stack([pts.min(0), pts.max(0)]), f"aabb_scale {a:g} (instant-ngp box)"
        if mode == "points":
            rel = meta.get("ply_file_path")
            if not isinstance(rel, str):
                raise DataError(path, "ply_file_path", "missing (needed by --dataparser.scene-box points)")
            ply = confined_path(self.config.data, rel, path, "ply_file_path")
            pts = read_ply_points(ply, "ply_file_path")
            if len(pts) < 8:
                raise DataError(ply, "element vertex", f"{len(pts)} points are too few for a scene box")
            lo, hi = self.config.points_percentiles
            w = to_world(pts)
            box = np.stack([np.percentile(w, lo, axis=0), np.percentile(w, hi, axis=0)])
            pad = (box[1] - box[0]) * self.config.box_padding
            return box + np.stack([-pad, pad]), f"{len(pts)} sparse points ({lo:g}-{hi:g} percentiles, padded)"
        s = self.config.scene_scale
        return np.array([[-s, -s, -s], [s, s, s]], dtype=np.float64), f"scene_scale {s:g}"

    def _exported_transform(self) -> np.ndarray:
        """nerfstudio's ``dataparser_transforms.json`` transform: orient/centre composed with applied_transform (the
        map from the capture's original world, e.g. COLMAP's, to the normalised one, before scaling)."""
        t = np.concatenate([self._frames.transform, [[0.0, 0.0, 0.0, 1.0]]])
        applied = self._meta.get("applied_transform")
        if applied is not None:
            a = _matrix(applied, self.transforms_path, "applied_transform")
            if a.shape != (3, 4) or not np.all(np.isfinite(a)):
                raise DataError(self.transforms_path, "applied_transform", f"expected 3x4 numbers, got {a.shape}")
            t = t @ np.concatenate([a, [[0.0, 0.0, 0.0, 1.0]]])
        return t[:3]

    # --------------------------------------------------------------------------------------------- splits
    def split_key(self, split: Split) -> str:
        """The field a split is read from: its file list (``test_filenames`` ...) or ``train_split_fraction``."""
        meta = self._meta
        lists = [k for k in ("train_filenames", "val_filenames", "test_filenames") if k in meta]
        if not lists:
            return "train_split_fraction"
        # nerfstudio trains on train and validates on val, and ns-eval / ns-render read test: our test split is
        # the test list, falling back to val (and the other way round)
        order = {"train": ["train"], "test": ["test", "val"], "val": ["val", "test"]}[split]
        key = next((f"{k}_filenames" for k in order if f"{k}_filenames" in meta), None)
        if key is None:
            raise DataError(self.transforms_path, f"{split}_filenames", f"missing while {', '.join(lists)} is given")
        return key

    def split_indices(self, split: Split) -> np.ndarray:
        f, meta, path = self._frames, self._meta, self.transforms_path
        n = len(f.files)
        key = self.split_key(split)
        if key != "train_split_fraction":
            names = meta[key]
            if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
                raise DataError(path, key, "must be a list of file names")
            index = {str(p): i for i, p in enumerate(self._source_files)}
            idx = []
            for j, name in enumerate(names):
                p = str(confined_path(self.config.data, name, path, f"{key}[{j}]"))
                if p not in index:
                    raise DataError(path, f"{key}[{j}]", f"{name!r} is not the file_path of any frame")
                idx.append(index[p])
            return np.array(sorted(set(idx)), dtype=np.int64)
        n_train = math.ceil(n * self.config.train_split_fraction)
        train = np.linspace(0, n - 1, n_train, dtype=int)
        if split == "train":
            return train
        rest = np.setdiff1d(np.arange(n), train)
        return rest

    @functools.cached_property
    def _source_files(self) -> list[Path]:
        """The frames' file_path values resolved, in frame order (before any images_N/ substitution)."""
        meta = self._meta
        files = sorted((confined_path(self.config.data, fr["file_path"], self.transforms_path, "file_path")
                        for fr in meta["frames"]), key=str)  # the order of _frames (by path string)
        _ = self._frames  # validates everything first
        return files

    def get_outputs(self, split: Split) -> DataparserOutputs:
        f = self._frames
        idx = self.split_indices(split)
        if len(idx) == 0:
            key = self.split_key(split)
            why = (f"is empty: the {split} split has no images" if key != "train_split_fraction" else
                   f"{self.config.train_split_fraction:g} of {len(f.files)} frames leaves no image for the {split} "
                   "split")
            raise DataError(self.transforms_path, key, why)
        intr = torch.from_numpy(f.intrinsics[idx]).float()
        h, w = f.hw
        cameras = Cameras(
            c2w=torch.from_numpy(f.c2w[idx]).float(), fx=intr[:, 0], fy=intr[:, 1], cx=intr[:, 2], cy=intr[:, 3],
            width=torch.full((len(idx),), w, dtype=torch.int64), height=torch.full((len(idx),), h, dtype=torch.int64),
            times=None if f.times is None else torch.from_numpy(f.times[idx]).float(),
            distortion=None if f.distortion is None else torch.from_numpy(f.distortion[idx]).float(),
            fisheye=torch.full((len(idx),), True) if f.fisheye else None,
        )
        masks = None
        if f.masks is not None:
            masks = ImageFileSource([f.masks[i] for i in idx], [f"{f.fields[i]}.mask_path" for i in idx],
                                    hw=f.hw, channels=3, downscale=f.resize)
        meta = {"transforms": str(self.transforms_path), "split_indices": idx, "scene_box_rule": f.box_rule,
                # nerfstudio's dataparser_transforms.json: file world -> normalised world
                "dataparser_transform": self._exported_transform().tolist(), "dataparser_scale": f.scale}
        return DataparserOutputs(
            images=ImageFileSource([f.files[i] for i in idx], [f.fields[i] for i in idx], hw=f.hw,
                                   channels=f.channels, downscale=f.resize),
            cameras=cameras,
            image_names=[f.files[i].name for i in idx],
            scene_box=torch.from_numpy(f.box).float(),
            near=self.config.near,
            far=self.config.far,
            has_alpha=f.channels == 4,
            forward_facing=False,
            family="nerfstudio",
            split=split,
            masks=masks,
            metadata=meta,
            source=self.transforms_path,
            field_names=self._field_names(),
            frame_index=[f.frames[i] for i in idx],
        )

    def _field_names(self) -> dict[str, str]:
        """Where transforms.json holds what DataparserOutputs checks: intrinsics at the top level or per frame."""
        meta = self._meta

        def per_frame(*keys: str) -> str:
            name = "/".join(keys)
            return name if all(k in meta for k in keys) else f"frames[{{i}}].{name}"

        box = {"aabb-scale": "aabb_scale", "points": "ply_file_path", "scene-scale": "scene_scale"}
        top = [k for k in DISTORTION_KEYS if k in meta]
        lens = "/".join(top) if top else "frames[{i}].distortion (k1, k2, k3, k4, p1, p2)"
        return {"c2w": "frames[{i}].transform_matrix", "focal": per_frame("fl_x", "fl_y"),
                "principal_point": per_frame("cx", "cy"), "times": "frames[{i}].time", "near_far": "near/far",
                "scene_box": box[self._box_mode()], "distortion": lens}


def _warn_shadowed_frame_values(meta: dict, entries: list[tuple[Path, int, dict]], path: Path) -> None:
    """A frame's intrinsic or distortion value that differs from the top-level one is not used (nerfstudio reads
    the top level whenever it has the key, and so do we): say so once, naming the first such frame, rather than
    train silently with a value the file contradicts."""
    shadowed = [(i, key, frame[key]) for _, i, frame in entries for key in INTRINSIC_KEYS + DISTORTION_KEYS
                if key in meta and key in frame and frame[key] != meta[key]]
    if shadowed:
        i, key, value = shadowed[0]
        more = f" (and {len(shadowed) - 1} more frame values)" if len(shadowed) > 1 else ""
        warnings.warn(f"{path} [frames[{i}].{key}]: {repr(value)[:40]} differs from the top-level {key} "
                      f"{meta[key]!r}, which is used, as nerfstudio does{more}", RunWarning, stacklevel=3)


def _matrix(value: object, path: Path, field: str) -> np.ndarray:
    if value is None:
        raise DataError(path, field, "missing")
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DataError(path, field, "not an array of numbers") from None
    if field.endswith("transform_matrix") and m.shape != (4, 4):
        raise DataError(path, field, f"expected 4x4, got shape {m.shape}")
    return m


_NERFSTUDIO_KEYS = ("frames", "camera_model", "fl_x", "fl_y")
"""Top-level keys of which any one makes a transforms.json nerfstudio's (its frames may then be what is wrong)."""


def detect(folder: Path) -> bool:
    """A nerfstudio folder holds transforms.json with frames or camera intrinsics (a file whose frames list is
    missing or malformed is still claimed, so that the parser names what is wrong with it)."""
    path = Path(folder) / "transforms.json"
    if not path.is_file():
        return False
    try:
        meta = _load_json(path)
    except DataError:
        return True  # claim it so that the parser reports what is wrong with the file
    return any(key in meta for key in _NERFSTUDIO_KEYS)


def near_miss(folder: Path) -> str | None:
    """A transforms.json that is not a nerfstudio one (no frames, no camera intrinsics)."""
    if (Path(folder) / "transforms.json").is_file() and not detect(folder):
        return "transforms.json without frames or camera intrinsics"
    return None


nerfstudio_dataparser = DataParserSpecification(
    config=NerfstudioDataParserConfig,
    description="nerfstudio transforms.json (ns-process-data / darenerf-process), optional per-frame time",
    detect=detect,
    priority=15,  # after LLFF: a darenerf-process folder holds both forms, LLFF's gives NDC rays
    near_miss=near_miss,
)


OUTLIER_RATIO = 10.0
"""A camera this many times farther from the centre than the median camera is worth a warning under auto scale."""


def _outlier_camera(c2w: np.ndarray) -> tuple[int, float, float] | None:
    """nerfstudio's auto scale fits the farthest camera into [-1, 1]^3: one wrong pose far away crowds every other
    camera (and the scene) into a corner of the grid, silently. (index, distance / median distance, median distance)
    of a camera over OUTLIER_RATIO times farther from the cameras' median position than the median camera, else
    None. Distances are taken from the cameras' median position, which one outlier does not move, in float64 and
    so that a wrong pose of 1e30 or 1e308 overflows nothing."""
    pos = np.asarray(c2w[:, :3, 3], dtype=np.float64)
    half = pos / 2 - np.median(pos, axis=0) / 2  # halved: a difference of two poses of 1e308 stays finite
    big = np.abs(half).max(axis=1)
    # each row's norm in units of its own largest coordinate: no square overflows (1e308) or underflows (1e-308)
    dist = big * np.linalg.norm(half / np.where(big > 0, big, 1.0)[:, None], axis=1)
    median = float(np.median(dist))
    far = int(np.argmax(dist))
    if len(dist) < 3 or median <= 0 or dist[far] <= OUTLIER_RATIO * median:
        return None
    return far, float(dist[far] / median), 2 * median
