"""The dataparser contract: any format reduces to images, cameras, a scene box and the scene's properties."""

from __future__ import annotations

import abc
import dataclasses
import math
import warnings
from pathlib import Path
from typing import Literal

import torch
import tyro
from torch import Tensor

from darenerf_plugin.configs.base import InstantiateConfig
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.images import ImageSource
from darenerf_plugin.data.scene import SceneInfo
from darenerf_plugin.errors import DataError, RunWarning

Split = Literal["train", "val", "test"]


@dataclasses.dataclass
class DataparserOutputs:
    """One split of a dataset, in the conventions every model relies on.

    Attributes:
        images: uint8 pixels, decoded lazily.
        cameras: one camera per image (OpenGL camera-to-world; per-camera intrinsics; times in [0, 1] if dynamic).
        image_names: a name per image (file name, or ``camXX/frame`` for video), for outputs and error messages.
        scene_box: (2, 3) axis-aligned box the scene lives in (world units; NDC units for NDC scenes).
        near: near bound of ray sampling (ray distance; NDC: 0).
        far: far bound of ray sampling (NDC: 1).
        has_alpha: images carry an alpha channel.
        forward_facing: forward-facing capture (NDC rays by default).
        family: dataset family, e.g. "blender", "dnerf", "llff", "plenoptic".
        split: which split this is.
        ndc_focal: for forward-facing captures, the (shared) focal length in pixels used by the NDC warp.
        ndc_box: for forward-facing captures, the scene box in NDC units (used when NDC rays are on).
        masks: per-image masks (nerfstudio's ``mask_path``): pixels whose mask is dark (< 128) are never trained
            on; None = every pixel trains.
        metadata: parser-specific extras (e.g. the pose transform applied, video cache paths).
        source: the file this split was read from (named in the errors of :meth:`check`; default: the images').
        field_names: how the format names the checked quantities in its files, for error messages: keys "c2w",
            "focal", "principal_point", "times", "near_far", "scene_box"; values may hold ``{i}`` (the camera).
        frame_index: for each camera, the index ``{i}`` stands for in ``field_names`` (where the format's file
            lists its cameras in another order than the split's, e.g. nerfstudio's sorted frames; default: the
            camera's position in the split).

    Every split is checked when it is built (:meth:`check`): geometry that can only produce NaN or infinite rays
    (a non-finite pose or focal length, float32 overflow, an infinite scene box, near >= far) is refused there, for
    every format, with a :class:`~darenerf_plugin.errors.DataError` naming the file and the field.
    """

    images: ImageSource
    cameras: Cameras
    image_names: list[str]
    scene_box: Tensor
    near: float
    far: float
    has_alpha: bool
    forward_facing: bool
    family: str
    split: str
    ndc_focal: float | None = None
    ndc_box: Tensor | None = None
    masks: ImageSource | None = None
    metadata: dict = dataclasses.field(default_factory=dict)
    source: Path | None = None
    field_names: dict[str, str] = dataclasses.field(default_factory=dict)
    frame_index: list[int] | None = None

    def __post_init__(self) -> None:
        if len(self.images) != len(self.cameras) or len(self.image_names) != len(self.cameras):
            raise ValueError(
                f"{len(self.images)} images, {len(self.cameras)} cameras, {len(self.image_names)} names: must match"
            )
        if self.frame_index is not None and len(self.frame_index) != len(self.cameras):
            raise ValueError(f"{len(self.frame_index)} frame indices for {len(self.cameras)} cameras: must match")
        if self.masks is not None and (len(self.masks) != len(self.images) or self.masks.hw != self.images.hw):
            raise ValueError(f"{len(self.masks)} masks of {self.masks.hw} for {len(self.images)} images of "
                             f"{self.images.hw}: must match")
        if tuple(self.scene_box.shape) != (2, 3):
            raise ValueError(f"scene_box must be (2, 3), got {tuple(self.scene_box.shape)}")
        self.check()

    def where(self, key: str, i: int | None = None) -> tuple[Path, str]:
        """(file, field) of the dataset that holds ``key`` (for camera i), for an error that names them."""
        default = {"c2w": "camera {i} pose", "focal": "camera {i} focal length",
                   "principal_point": "camera {i} principal point", "times": "camera {i} time",
                   "distortion": "camera {i} distortion",
                   "near_far": "near/far", "scene_box": "scene box"}[key]
        name = self.field_names.get(key, default)
        src = self.source or (Path(self.image_names[i]) if i is not None else Path(self.split))
        if i is None:
            return src, name.replace("{i}", "*")
        return src, name.format(i=i if self.frame_index is None else self.frame_index[i])

    def check(self) -> None:
        """Refuse geometry that can only produce NaN or infinite rays (see the class docstring)."""
        if len(self.cameras) == 0:
            raise DataError(*self.where("c2w"), f"the {self.split} split has no images")
        cams = self.cameras

        def first_bad(ok: Tensor) -> int | None:
            bad = (~ok).nonzero()
            return int(bad[0, 0]) if len(bad) else None

        # float32 is what the rays are computed in: a pose or focal length that is finite in the file may not be
        checks = [("c2w", torch.isfinite(cams.c2w).flatten(1).all(1), "is not finite in float32 (values beyond "
                   "3.4e38 overflow)"),
                  ("focal", torch.isfinite(cams.fx) & torch.isfinite(cams.fy) & (cams.fx > 0) & (cams.fy > 0),
                   "gives a focal length that is not a positive finite number (a field of view of 0 or pi?)"),
                  # a perspective camera sees less than 179 degrees across its image: a focal length of 1e-8
                  # pixels passes the test above, and its frustum box makes planes of tens of gigabytes
                  ("focal", (cams.fx > cams.width * HALF_TAN_179) & (cams.fy > cams.height * HALF_TAN_179),
                   "gives a field of view of 179 degrees or more across the image (a focal length far below the "
                   "image size; a perspective camera's is less)"),
                  ("principal_point", torch.isfinite(cams.cx) & torch.isfinite(cams.cy), "is not finite"),
                  ("c2w", (cams.width >= 1) & (cams.height >= 1), "has an empty image size")]
        if cams.times is not None:
            checks.append(("times", torch.isfinite(cams.times) & (cams.times >= 0) & (cams.times <= 1),
                           "must be a finite time in [0, 1]"))
        for key, ok, problem in checks:
            i = first_bad(ok)
            if i is not None:
                path, name = self.where(key, i)
                raise DataError(path, name, f"{problem} (image {self.image_names[i]})")
        if cams.distortion is not None:
            self._check_distortion()
        box = self.scene_box
        if not bool(torch.isfinite(box).all()) or not bool((box[0] < box[1]).all()):
            raise DataError(*self.where("scene_box"), f"gives a scene box {box.tolist()} that is not finite with "
                                                        f"min < max (a near bound too close to 0?)")
        if not (math.isfinite(self.near) and math.isfinite(self.far) and 0 <= self.near < self.far):
            raise DataError(*self.where("near_far"), f"need finite 0 <= near < far, got {self.near}, {self.far}")
        if self.ndc_focal is not None and not (math.isfinite(self.ndc_focal) and self.ndc_focal > 0):
            raise DataError(*self.where("focal", 0), f"NDC focal length {self.ndc_focal} is not positive and finite")
        if self.ndc_box is not None and not (bool(torch.isfinite(self.ndc_box).all())
                                             and bool((self.ndc_box[0] < self.ndc_box[1]).all())):
            raise DataError(*self.where("scene_box"), f"NDC box {self.ndc_box.tolist()} needs finite min < max")

    def _check_distortion(self) -> None:
        """A lens model the ray generator cannot invert inside the image is refused: its rays near the border
        would not pass through their pixels (see :func:`~darenerf_plugin.kernels.rays.undistortion_error_px`).
        One pixel of round trip is the bound: a calibration from COLMAP or OpenCV inverts to < 1e-3 px."""
        from darenerf_plugin.kernels.rays import undistortion_error_px

        cams = self.cameras
        err = undistortion_error_px(cams.fx, cams.fy, cams.cx, cams.cy, cams.width, cams.height, cams.distortion,
                                    cams.fisheye)
        bad = (err > MAX_UNDISTORTION_ERROR_PX).nonzero()
        if len(bad):
            i = int(bad[0, 0])
            fish = cams.fisheye is not None and bool(cams.fisheye[i])
            names = ("k1", "k2", "k3", "k4") if fish else ("k1", "k2", "p1", "p2")
            vals = ", ".join(f"{k}={float(v):.4g}" for k, v in zip(names, cams.distortion[i]))
            path, name = self.where("distortion", i)
            raise DataError(path, name, f"the lens distortion ({vals}) cannot be inverted over the image: a border "
                                        f"pixel's ray comes back {float(err[i]):.3g} px off its pixel (image "
                                        f"{self.image_names[i]}; a real calibration inverts to < 0.001 px)")

    @property
    def dynamic(self) -> bool:
        return self.cameras.times is not None

    @property
    def num_times(self) -> int:
        if self.cameras.times is None:
            return 1
        return int(torch.unique(self.cameras.times).numel())


@dataclasses.dataclass
class DataParserConfig(InstantiateConfig):
    """Base config of every dataparser."""

    data: tyro.conf.Suppress[Path] = Path(".")
    """Dataset folder (always set from the run's --data)."""


MAX_UNDISTORTION_ERROR_PX = 1.0
"""Round trip (undistort, then distort) of a border pixel beyond which a lens model is refused as not invertible."""

HALF_TAN_179 = 0.5 * math.tan(math.radians(0.5))
"""focal / image size below which the field of view across the image reaches 179 degrees: 2 atan(size / (2 f))."""


def check_splits(train: DataparserOutputs, other: DataparserOutputs) -> None:
    """Refuse an evaluation split that does not fit the training split (checked before the first step)."""
    if train.dynamic != other.dynamic:
        has, lacks = (train, other) if train.dynamic else (other, train)
        path, name = lacks.where("times", 0)
        raise DataError(path, name, f"the {lacks.split} split has no times but the {has.split} split has: a "
                                    f"dynamic scene needs a time on every image of every split")
    if train.images.channels != other.images.channels:
        raise DataError(other.source or Path(other.split), "images",
                        f"the {other.split} images have {other.images.channels} channels but the {train.split} "
                        f"images have {train.images.channels}")
    if same_image_files(train, other):
        # a warning, not an error: some datasets evaluate on their training views on purpose
        named = f" ({train.source.name})" if train.source is not None else ""
        warnings.warn(f"{other.source or other.split}: the {other.split} split holds the same {len(other.images)} "
                      f"images as the training split{named}: its scores measure the fit of the training "
                      "views, not novel views", RunWarning, stacklevel=2)


def single_time(train: DataparserOutputs) -> float | None:
    """The one time every training image has, when the training split has times but only one distinct value (a
    D-NeRF JSON whose frames all say 0, a video of one frame): such a scene is still, and trains as a static one."""
    t = train.cameras.times
    if t is None or int(torch.unique(t).numel()) > 1:
        return None
    return float(t[0])


def drop_single_time(train: DataparserOutputs, *others: DataparserOutputs) -> str | None:
    """Remove the times of a still scene (:func:`single_time`) from the training split and ``others``, so that no
    time planes are built for one instant (the data decides what is simulated); returns why ("all N training
    images have time t"), for components.json and errors, or None when the scene has no times or several. An
    evaluation split with other times is warned about: one training instant cannot predict them, and its images
    are scored against the still scene."""
    value = single_time(train)
    if value is None:
        return None
    for other in others:
        t = other.cameras.times
        if t is not None and bool((t != value).any()):
            warnings.warn(f"{other.source or other.split}: the {other.split} split has times other than the training "
                          f"split's one time {value:g}: the scene trains as a static one and those images are "
                          "scored against it", RunWarning, stacklevel=2)
    for out in (train, *others):
        out.cameras = dataclasses.replace(out.cameras, times=None)
    return f"all {len(train.images)} training images have time {value:g}"


def same_image_files(a: DataparserOutputs, b: DataparserOutputs) -> bool:
    """Both splits are read from the same set of image files (formats whose images are not files: False)."""
    files_a, files_b = getattr(a.images, "paths", None), getattr(b.images, "paths", None)
    if files_a is None or files_b is None:
        return False
    return sorted(map(str, files_a)) == sorted(map(str, files_b))


class DataParser(abc.ABC):
    """Reads one dataset format. Subclasses implement :meth:`get_outputs`.

    A parser validates everything it reads and raises :class:`~darenerf_plugin.errors.DataError` naming the file and
    the field at fault; it never writes anything.
    """

    config: DataParserConfig

    def __init__(self, config: DataParserConfig):
        self.config = config

    @abc.abstractmethod
    def get_outputs(self, split: Split) -> DataparserOutputs:
        """Parse one split (cheap: images are decoded lazily)."""

    def scene_info(self) -> SceneInfo:
        """Properties of the training split that decide which components a run builds."""
        out = self.get_outputs("train")
        still = drop_single_time(out)
        box = out.scene_box.tolist()
        return SceneInfo(
            family=out.family,
            dynamic=out.dynamic,
            forward_facing=out.forward_facing,
            has_alpha=out.has_alpha,
            num_times=out.num_times,
            image_hw=out.images.hw,
            num_train_images=len(out.images),
            scene_box=(tuple(box[0]), tuple(box[1])),
            near=out.near,
            far=out.far,
            kind_why=still or "",
        )
