"""What a method needs to know about a scene before it is built (cheap to compute, no image decoding)."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """Properties of a dataset that decide which components a run builds.

    Attributes:
        family: dataset family the parser recognised ("blender", "dnerf", "llff", "plenoptic", or a plugin's own);
            presets follow it (the paper's settings differ per family).
        dynamic: the scene has per-image times (so time planes are needed).
        forward_facing: a forward-facing capture (so NDC rays are used by default).
        has_alpha: the images carry an alpha channel (so a background colour is composited).
        num_times: number of distinct training times (1 for static scenes).
        image_hw: (height, width) of the training images after downscaling.
        num_train_images: number of training images (video: cameras x frames).
        scene_box: ((xmin, ymin, zmin), (xmax, ymax, zmax)) in world (or NDC) units.
        near: near bound of ray sampling.
        far: far bound of ray sampling.
        kind_why: why the scene is of its kind when its files alone would suggest the other one (a still scene
            whose images all carry one time), for the errors and notes that name the kind; "" otherwise.
    """

    family: str
    dynamic: bool
    forward_facing: bool
    has_alpha: bool
    num_times: int
    image_hw: tuple[int, int]
    num_train_images: int
    scene_box: tuple[tuple[float, float, float], tuple[float, float, float]]
    near: float
    far: float
    kind_why: str = ""

    @property
    def kind(self) -> str:
        """"dynamic" or "static"."""
        return "dynamic" if self.dynamic else "static"


def default_scene_info(kind: str = "dynamic") -> SceneInfo:
    """A stand-in scene used to build configs for ``--help`` when no data folder is given."""
    dynamic = kind == "dynamic"
    return SceneInfo(
        family="dnerf" if dynamic else "blender",
        dynamic=dynamic,
        forward_facing=False,
        has_alpha=True,
        num_times=50 if dynamic else 1,
        image_hw=(100, 100),
        num_train_images=50,
        scene_box=((-1.5, -1.5, -1.5), (1.5, 1.5, 1.5)),
        near=2.0,
        far=6.0,
    )
