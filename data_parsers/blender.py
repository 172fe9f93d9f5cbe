"""Blender / NeRF-synthetic and D-NeRF: ``transforms_{train,val,test}.json`` plus PNG images.

Format (NeRF-synthetic, Mildenhall et al.; D-NeRF adds a per-frame ``time`` in [0, 1]):
``{"camera_angle_x": <horizontal FOV, rad>, "frames": [{"file_path": "./train/r_0", "transform_matrix": 4x4,
"time"?: t}, ...]}``. ``transform_matrix`` is camera-to-world in OpenGL camera axes; ``file_path`` usually has no
extension (".png" is appended; where no PNG of that name exists, the one image of that name in another format).
Images are straight-alpha RGBA; the pipeline composites them on white (as NeRF, D-NeRF, HexPlane and K-Planes do)
because they carry alpha.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch

from darenerf_plugin.configs.base import builds
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.dataparser import DataParser, DataParserConfig, DataparserOutputs, Split
from darenerf_plugin.data.image_files import IMAGE_SUFFIXES
from darenerf_plugin.data.images import ImageFileSource
from darenerf_plugin.data.validate import check_rigid, check_unique_images, common_image_header, read_json_object
from darenerf_plugin.errors import DataError
from darenerf_plugin.registry import DataParserSpecification
from darenerf_plugin.data.frame_list import frame_entries
from darenerf_plugin.utils.io import confined_path


@dataclasses.dataclass
class BlenderDataParserConfig(DataParserConfig):
    """NeRF-synthetic / D-NeRF JSON dataset."""

    downscale: int = 0
    """Integer downscaling factor (area averaging, premultiplied alpha). 0 = auto: D-NeRF's protocol factor 2
    (800x800 -> 400x400) for a D-NeRF scene (frames with times) whose images are 800 pixels wide or more; 1 for
    NeRF-synthetic, whose protocol trains at full size, and for smaller images."""
    scene_bound: float = 1.5
    """Half size of the cubic scene box [-b, b]^3 (HexPlane and nerfstudio use 1.5 for both datasets)."""
    near: float = 2.0
    """Near bound along the ray (NeRF-synthetic / D-NeRF convention: cameras at radius 4, near 2, far 6)."""
    far: float = 6.0
    """Far bound along the ray."""
    val_fallback_to_test: bool = True
    """Use transforms_test.json for the val split when transforms_val.json is absent. The val split is part of the
    dataparser API (``get_outputs("val")``, as nerfstudio's) for plugins; the commands here train on train and
    evaluate on test, and never read transforms_val.json."""


def _finite_number(value: object, path: Path, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataError(path, field, f"expected a finite number, got {value!r}")
    return float(value)


@builds(BlenderDataParserConfig)
class BlenderDataParser(DataParser):
    config: BlenderDataParserConfig

    def __init__(self, config: BlenderDataParserConfig):
        super().__init__(config)
        if config.downscale < 0:
            raise DataError(config.data, "downscale", f"must be >= 1 (or 0 = auto), got {config.downscale}")
        if not config.far > config.near:
            raise DataError(config.data, "near/far", f"far ({config.far}) must exceed near ({config.near})")

    def _split_file(self, split: Split) -> Path:
        path = self.config.data / f"transforms_{split}.json"
        if split == "val" and not path.exists() and self.config.val_fallback_to_test:
            path = self.config.data / "transforms_test.json"
        return path

    def get_outputs(self, split: Split) -> DataparserOutputs:
        root = self.config.data
        path = self._split_file(split)
        meta = read_json_object(path)
        if "camera_angle_x" not in meta:
            raise DataError(path, "camera_angle_x", "missing")
        fov = _finite_number(meta["camera_angle_x"], path, "camera_angle_x")
        if not 0 < fov < math.pi:
            raise DataError(path, "camera_angle_x", f"must be in (0, pi) radians, got {fov}")
        c2ws, files, fields, names, times = [], [], [], [], []
        entries = frame_entries(meta, path)
        for i, frame, rel in entries:
            where = f"frames[{i}]"
            bare = not Path(rel).suffix
            file = confined_path(root, rel + ".png" if bare else rel, path, f"{where}.file_path")
            if bare and not file.exists():
                file = _other_image_extension(file, path, f"{where}.file_path")
            if not file.is_file():
                why = "is a directory, not an image file" if file.is_dir() else "image file is missing"
                raise DataError(file, f"{path.name} {where}.file_path", why)
            mat = frame.get("transform_matrix")
            if mat is None:
                raise DataError(path, f"{where}.transform_matrix",
                                "missing (every frame needs its 4x4 camera-to-world)")
            try:
                m = np.asarray(mat, dtype=np.float64)
            except (TypeError, ValueError):
                raise DataError(path, f"{where}.transform_matrix", "not a 4x4 array of numbers") from None
            if m.shape != (4, 4):
                raise DataError(path, f"{where}.transform_matrix", f"expected 4x4, got shape {m.shape}")
            check_rigid(m, path, f"{where}.transform_matrix")
            if "time" in frame:
                t = _finite_number(frame["time"], path, f"{where}.time")
                if not 0.0 <= t <= 1.0:
                    raise DataError(path, f"{where}.time", f"must be in [0, 1], got {t}")
                times.append(t)
            c2ws.append(m[:3, :4])
            files.append(file)
            fields.append(f"{path.name} {where}")
            names.append(file.name)
        if times and len(times) != len(entries):
            missing = next(i for i, f, _ in entries if "time" not in f)
            raise DataError(path, f"frames[{missing}].time", "missing while other frames have a time")
        check_unique_images(files, [i for i, _, _ in entries], c2ws, path)

        w0, h0, channels = common_image_header(files, fields)
        f = self.config.downscale
        note = None
        if f == 0:  # the family's protocol resolution
            f = 2 if times and w0 >= 800 else 1
            note = (f"downscale auto: {f} ({w0}x{h0} -> {w0 // f}x{h0 // f}, "
                    + ("D-NeRF protocol)" if f > 1 else ("below D-NeRF's 800 full size)" if times else
                                                         "NeRF-synthetic trains at full size)")))
        hw = (h0 // f, w0 // f)
        if min(hw) < 1:
            raise DataError(files[0], "downscale", f"factor {f} leaves no pixels of a {w0}x{h0} image")

        c2w = torch.from_numpy(np.stack(c2ws)).float()
        t = torch.tensor(times, dtype=torch.float32) if times else None
        cameras = Cameras.from_fov(c2w, w0, h0, fov, times=t)
        if f > 1:
            cameras = cameras.scaled(f)
        b = self.config.scene_bound
        return DataparserOutputs(
            images=ImageFileSource(files, fields, hw=hw, channels=channels, downscale=f),
            cameras=cameras,
            image_names=names,
            scene_box=torch.tensor([[-b, -b, -b], [b, b, b]], dtype=torch.float32),
            near=self.config.near,
            far=self.config.far,
            has_alpha=channels == 4,
            forward_facing=False,
            family="dnerf" if times else "blender",
            split=split,
            metadata={"resolution": note} if note else {},
            source=path,
            field_names={"c2w": "frames[{i}].transform_matrix", "focal": "camera_angle_x",
                         "principal_point": "camera_angle_x", "times": "frames[{i}].time", "near_far": "near/far",
                         "scene_box": "scene_bound"},
        )


def _other_image_extension(png: Path, path: Path, field: str) -> Path:
    """A file_path without an extension means ".png" (NeRF-synthetic, D-NeRF, nerfstudio's Blender parser); where
    no such PNG exists but exactly one image of that name in another format does (a copy converted to JPEG), that
    one. Several candidates are ambiguous: an error naming them."""
    if not png.parent.is_dir():
        return png
    found = sorted(p for p in png.parent.iterdir()
                   if p.stem == png.stem and p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if len(found) > 1:
        raise DataError(path, field, f"no extension and several images named {png.stem}: "
                                     f"{', '.join(p.name for p in found)}; give the extension")
    return found[0] if found else png


def detect(folder: Path) -> bool:
    """A Blender-format folder holds transforms_train.json."""
    return (Path(folder) / "transforms_train.json").is_file()


def near_miss(folder: Path) -> str | None:
    """Other splits' transforms_*.json without the training split's."""
    others = sorted(p.name for p in Path(folder).glob("transforms_*.json") if p.is_file())
    if others:
        return f"{', '.join(others)} but no transforms_train.json"
    return None


blender_dataparser = DataParserSpecification(
    config=BlenderDataParserConfig,
    description="NeRF-synthetic and D-NeRF (transforms_*.json with optional per-frame time)",
    detect=detect,
    priority=10,
    near_miss=near_miss,
)
