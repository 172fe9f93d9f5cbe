"""The dataparser contract: any format reduces to images, cameras, a scene box and the scene's properties."""

from __future__ import annotations

import abc
import dataclasses
from pathlib import Path
from typing import Literal

import torch
import tyro
from torch import Tensor

from darenerf_plugin.configs.base import InstantiateConfig
from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.images import ImageSource
from darenerf_plugin.data.scene import SceneInfo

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
        metadata: parser-specific extras (e.g. the pose transform applied, video cache paths).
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
    metadata: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.images) != len(self.cameras) or len(self.image_names) != len(self.cameras):
            raise ValueError(
                f"{len(self.images)} images, {len(self.cameras)} cameras, {len(self.image_names)} names: must match"
            )
        if tuple(self.scene_box.shape) != (2, 3):
            raise ValueError(f"scene_box must be (2, 3), got {tuple(self.scene_box.shape)}")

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
        )
