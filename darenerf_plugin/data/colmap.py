"""Read a COLMAP sparse model with pycolmap into plain arrays (poses, intrinsics, distortion, points, visibility).

Both layouts are read: COLMAP 3.x (``cameras``, ``images``, ``points3D``) and COLMAP >= 3.12 / 4.x, which adds
``rigs`` and ``frames`` (pycolmap synthesises trivial rigs and frames for the older layout). Each file may be
``.bin`` or ``.txt``; the three files must share one format. Quaternions never pass through our code: pycolmap
returns rotation matrices (its Python API orders quaternions xyzw while the files store wxyz, the classic bug).
"""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np

from darenerf_plugin.data.colmap_files import BINARY_READER, check_binary_model, layout_files
from darenerf_plugin.data.colmap_model_refs import diagnose
from darenerf_plugin.data.colmap_text import TEXT_READER
from darenerf_plugin.data.poses import colmap_to_opengl_c2w
from darenerf_plugin.errors import DataError

REQUIRED = ("cameras", "images", "points3D")

# name -> how (fx, fy, cx, cy, k1, k2, p1, p2) are read from the params vector
_MODELS = {
    "SIMPLE_PINHOLE": lambda p: (p[0], p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0),
    "PINHOLE": lambda p: (p[0], p[1], p[2], p[3], 0.0, 0.0, 0.0, 0.0),
    "SIMPLE_RADIAL": lambda p: (p[0], p[0], p[1], p[2], p[3], 0.0, 0.0, 0.0),
    "RADIAL": lambda p: (p[0], p[0], p[1], p[2], p[3], p[4], 0.0, 0.0),
    "OPENCV": lambda p: tuple(p[:8]),
}
_N_PARAMS = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8}


@dataclasses.dataclass(frozen=True)
class ColmapModel:
    """The registered images of a model, in the model's image order.

    Attributes:
        names: image names (relative to the image folder).
        image_ids: COLMAP image ids.
        c2w: (N, 3, 4) OpenGL camera-to-world.
        intrinsics: (N, 6) fx, fy, cx, cy, width, height of each image's camera (COLMAP pixels).
        distortion: (N, 4) OpenCV k1, k2, p1, p2 (zeros for pinhole models).
        camera_models: per image, the COLMAP model name.
        points: (P, 3) 3D points.
        visible: per image, the indices into ``points`` of the points it observes.
        unregistered: names of images in the model without a pose.
        images_file, points_file: the files (for error messages).
    """

    names: list[str]
    image_ids: list[int]
    c2w: np.ndarray
    intrinsics: np.ndarray
    distortion: np.ndarray
    camera_models: list[str]
    points: np.ndarray
    visible: list[np.ndarray]
    unregistered: list[str]
    images_file: Path
    points_file: Path


def model_files(model_dir: Path) -> tuple[str, dict[str, Path]]:
    """The model's format ("bin" or "txt") and its three files; a missing one is a DataError naming it."""
    if not model_dir.is_dir():
        raise DataError(model_dir, "colmap_model", "COLMAP model folder is missing")
    cams = [e for e in ("bin", "txt") if (model_dir / f"cameras.{e}").is_file()]
    if not cams:
        raise DataError(model_dir / "cameras.bin", "cameras", "missing (expected cameras.bin or cameras.txt)")
    ext = cams[0]
    files = {name: model_dir / f"{name}.{ext}" for name in REQUIRED}
    for name, path in files.items():
        if not path.is_file():
            raise DataError(path, name, f"missing (the model's cameras file is {ext}; {name}.{ext} must sit beside it)")
    return ext, files


def _cam_from_world(image):  # noqa: ANN001, ANN202 - pycolmap object
    cfw = image.cam_from_world
    return cfw() if callable(cfw) else cfw  # a method since pycolmap 3.12 (rigs), a property before


def _registered(image) -> bool:  # noqa: ANN001
    return bool(image.has_pose if hasattr(image, "has_pose") else image.registered)


def diagnose_refusal(model_dir: Path, ext: str, files: dict[str, Path]) -> DataError | None:
    """Why pycolmap refused the model, naming the file and the line (text) or record (binary) and the field, or
    None when our checks find nothing. Run only once pycolmap has refused it, so that these checks never refuse a
    model COLMAP reads (a binary model's counts and lengths were checked before pycolmap, by the walk)."""
    try:
        layout = layout_files(model_dir, ext)  # rigs without frames or frames without rigs
    except DataError as exc:
        return exc
    try:
        return diagnose({**files, **layout}, TEXT_READER if ext == "txt" else BINARY_READER)
    except (struct.error, KeyError, IndexError):  # a binary file the walk passed and the reader cannot: say nothing
        return None


def read_colmap_model(model_dir: Path) -> ColmapModel:
    """Read ``model_dir`` (a ``sparse/N`` folder) with pycolmap and validate what we use.

    Raises:
        DataError: missing files, unreadable or damaged files (naming the file and the field or line), unsupported
            camera models (naming the camera), empty models.
    """
    import pycolmap

    ext, files = model_files(model_dir)
    if ext == "bin":  # before pycolmap, which trusts the files' counts and can allocate gigabytes on a damaged one
        check_binary_model(model_dir)
    if hasattr(pycolmap, "logging"):
        pycolmap.logging.minloglevel = 2  # COLMAP logs every read at INFO level
    rec = pycolmap.Reconstruction()
    try:
        (rec.read_binary if ext == "bin" else rec.read_text)(str(model_dir))
    except Exception as exc:  # pycolmap raises ValueError / RuntimeError with COLMAP's check message
        found = diagnose_refusal(model_dir, ext, files)
        raise (found or DataError(model_dir, f"{ext} model", f"pycolmap cannot read it: {exc}")) from None

    names, ids, c2ws, intr, dist, models, unregistered = [], [], [], [], [], [], []
    for image_id in sorted(rec.images):
        img = rec.images[image_id]
        if not _registered(img):
            unregistered.append(img.name)
            continue
        cam = rec.cameras[img.camera_id]
        model = cam.model_name if hasattr(cam, "model_name") else str(cam.model.name)
        if model not in _MODELS:
            raise DataError(files["cameras"], f"camera {img.camera_id}.model",
                            f"unsupported camera model {model} (used by image {img.name!r}); supported: "
                            f"{', '.join(_MODELS)}")
        params = np.asarray(cam.params, dtype=np.float64)
        if len(params) != _N_PARAMS[model] or not np.all(np.isfinite(params)):
            raise DataError(files["cameras"], f"camera {img.camera_id}.params",
                            f"{model} needs {_N_PARAMS[model]} finite parameters, got {params.tolist()}")
        fx, fy, cx, cy, k1, k2, p1, p2 = _MODELS[model](params)
        if not (fx > 0 and fy > 0):
            raise DataError(files["cameras"], f"camera {img.camera_id}.params", f"focal length must be positive, "
                                                                               f"got {fx}, {fy}")
        cfw = _cam_from_world(img)
        c2w = colmap_to_opengl_c2w(np.asarray(cfw.rotation.matrix()), np.asarray(cfw.translation))
        if not np.all(np.isfinite(c2w)):
            raise DataError(files["images"], f"images[{image_id}].pose", "holds NaN or infinity")
        names.append(img.name)
        ids.append(image_id)
        c2ws.append(c2w)
        intr.append((fx, fy, cx, cy, float(cam.width), float(cam.height)))
        dist.append((k1, k2, p1, p2))
        models.append(model)

    slot = {image_id: i for i, image_id in enumerate(ids)}
    point_ids = sorted(rec.points3D)
    points = np.array([rec.points3D[p].xyz for p in point_ids], dtype=np.float64).reshape(-1, 3)
    seen: list[list[int]] = [[] for _ in ids]
    for k, pid in enumerate(point_ids):
        for el in rec.points3D[pid].track.elements:
            i = slot.get(el.image_id)
            if i is not None:
                seen[i].append(k)
    visible = [np.unique(np.array(v, dtype=np.int64)) for v in seen]
    return ColmapModel(
        names=names, image_ids=ids, c2w=np.array(c2ws).reshape(-1, 3, 4), intrinsics=np.array(intr).reshape(-1, 6),
        distortion=np.array(dist).reshape(-1, 4), camera_models=models, points=points, visible=visible,
        unregistered=unregistered, images_file=files["images"], points_file=files["points3D"],
    )
