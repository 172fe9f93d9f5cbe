"""Structure-from-motion with pycolmap: SIFT features, exhaustive or sequential matching, incremental mapping, and
undistortion where the camera model has distortion.

Written against pycolmap >= 3.12 (tested with 4.2): ``extract_features`` / ``match_exhaustive`` /
``match_sequential`` / ``incremental_mapping`` / ``undistort_images``. All images share one camera (one device
and zoom, as ns-process-data assumes by default). COLMAP logs at INFO level are silenced; each stage reports
progress instead.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path
from typing import Literal

from darenerf_plugin.process.frames import ProcessError
from darenerf_plugin.utils.progress import status

CameraModel = Literal["SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "OPENCV"]
Matching = Literal["exhaustive", "sequential"]
DISTORTED = ("SIMPLE_RADIAL", "OPENCV")


@dataclasses.dataclass
class SfmOptions:
    """Options of the reconstruction."""

    camera_model: CameraModel = "OPENCV"
    matching: Matching = "exhaustive"
    min_registered: float = 0.5
    max_image_size: int = 3200
    threads: int = -1
    gpu: bool = False
    seed: int = 0


@dataclasses.dataclass
class SfmResult:
    """The reconstruction: the model folder (undistorted when the camera had distortion), its image folder and how
    many of the input images it registered."""

    model_dir: Path
    image_dir: Path
    registered: int
    total: int
    seconds: dict[str, float]


def _quiet_colmap() -> None:
    import pycolmap

    if hasattr(pycolmap, "logging"):
        pycolmap.logging.minloglevel = 2


def reconstruct(images: Path, work: Path, options: SfmOptions) -> SfmResult:
    """Run SfM on every image of ``images`` (work files under ``work``); the largest model is kept.

    Raises:
        ProcessError: fewer than ``min_registered`` of the images registered (saying how many, and what to try).
    """
    import pycolmap

    _quiet_colmap()
    names = sorted(p.name for p in images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if len(names) < 3:
        raise ProcessError(f"{images}: {len(names)} image(s); structure-from-motion needs at least 3")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    db = work / "database.db"
    device = pycolmap.Device.cuda if options.gpu else pycolmap.Device.cpu
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    status(f"[1/4] features: SIFT on {len(names)} images ({options.camera_model} camera shared by all)")
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = options.threads
    # pycolmap 4 moved max_image_size from the SIFT options onto the extraction options
    target = extraction if hasattr(extraction, "max_image_size") else extraction.sift
    target.max_image_size = options.max_image_size
    pycolmap.extract_features(db, images, image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=device)
    seconds["features"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pairs = len(names) * (len(names) - 1) // 2 if options.matching == "exhaustive" else None
    status(f"[2/4] matching: {options.matching}" + (f" ({pairs} image pairs)" if pairs else ""))
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = options.threads
    if options.matching == "exhaustive":
        pycolmap.match_exhaustive(db, matching_options=matching, device=device)
    else:
        pycolmap.match_sequential(db, matching_options=matching, device=device)
    seconds["matching"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    status("[3/4] incremental mapping")
    mapper = pycolmap.IncrementalPipelineOptions()
    mapper.num_threads = options.threads
    # COLMAP's default (-1) seeds its RANSAC and view selection from the clock: two runs on one capture could give
    # two reconstructions. A fixed seed makes a run repeatable on one machine.
    mapper.random_seed = options.seed
    registered = [0]

    def on_image() -> None:
        registered[0] += 1
        if registered[0] % 10 == 0:
            status(f"      {registered[0]} images registered ({time.perf_counter() - t0:.0f} s)")

    sparse = work / "sparse"
    sparse.mkdir()
    models = pycolmap.incremental_mapping(db, images, sparse, options=mapper, next_image_callback=on_image)
    seconds["mapping"] = time.perf_counter() - t0
    sizes = {k: m.num_reg_images() for k, m in models.items()}
    best = max(sizes, key=sizes.get) if sizes else None
    n_reg = sizes[best] if best is not None else 0
    if best is None or n_reg < max(3, options.min_registered * len(names)):
        parts = f" in {len(sizes)} separate models" if len(sizes) > 1 else ""
        hint = ("sequential" if options.matching == "exhaustive" else "exhaustive")
        raise ProcessError(
            f"{images}: only {n_reg} of {len(names)} images registered{parts} (need "
            f"{options.min_registered:.0%}); try: more overlap between views and sharper images (video: a larger "
            f"--num-frames), --matching {hint}, --camera-model SIMPLE_RADIAL, or lower --min-registered")
    model = models[best]
    model_dir = sparse / str(best)
    model.write(model_dir)

    t0 = time.perf_counter()
    if options.camera_model in DISTORTED:
        status(f"[4/4] undistorting {n_reg} images ({options.camera_model} -> PINHOLE)")
        und = work / "undistorted"
        pycolmap.undistort_images(und, model_dir, images)
        # COLMAP writes <und>/images and <und>/sparse (the model directly, no 0/ level)
        model_dir, image_dir = und / "sparse", und / "images"
    else:
        status(f"[4/4] no distortion to remove ({options.camera_model})")
        image_dir = images
    seconds["undistortion"] = time.perf_counter() - t0
    return SfmResult(model_dir=model_dir, image_dir=image_dir, registered=n_reg, total=len(names), seconds=seconds)
