"""Structure-from-motion with pycolmap: SIFT features, exhaustive or sequential matching, incremental mapping, and
undistortion where the camera model has distortion.

Written against pycolmap >= 3.12 (tested with 4.2): ``extract_features`` / ``match_exhaustive`` /
``match_sequential`` / ``incremental_mapping`` / ``undistort_images``. All images share one camera (one device
and zoom, as ns-process-data assumes by default). Each stage reports progress; what COLMAP and its image decoders
write to the terminal (their log, libpng's messages) goes to ``colmap.log`` in the work folder instead, unless
``verbose`` asks for it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Literal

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
    verbose: bool = False


@dataclasses.dataclass
class SfmResult:
    """The reconstruction: the model folder (undistorted when the camera had distortion), its image folder and how
    many of the input images it registered."""

    model_dir: Path
    image_dir: Path
    registered: int
    total: int
    seconds: dict[str, float]


@contextlib.contextmanager
def _colmap_log_level(level: int) -> Iterator[None]:
    """COLMAP's (process-wide) log level inside the block; 0 is INFO, 2 ERROR."""
    import pycolmap

    if not hasattr(pycolmap, "logging"):
        yield
        return
    old, pycolmap.logging.minloglevel = pycolmap.logging.minloglevel, level
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _terminal_stream(stream: IO[str], fd: int, copy: int) -> IO[str]:
    """A text stream on ``copy`` (a duplicate of ``fd`` made before the redirection) when ``stream`` writes to
    ``fd`` itself, so that our own lines still reach the terminal; any other stream (a test's capture) is kept."""
    try:
        own = stream.fileno() == fd
    except (AttributeError, OSError, ValueError):
        own = False
    if not own:
        return stream
    return open(copy, "w", encoding=getattr(stream, "encoding", None), errors=getattr(stream, "errors", None),
                buffering=1, closefd=False)


def _flush_c_stdio() -> None:
    """Native code's buffered stdout must land in the log before the terminal is given back."""
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def native_output_to(log: Path) -> Iterator[None]:
    """Send what native code writes to file descriptors 1 and 2 (COLMAP's log, libpng's messages) to ``log``;
    Python's ``sys.stdout`` / ``sys.stderr`` still reach the terminal."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    old = sys.stdout, sys.stderr
    try:
        with open(log, "ab") as f:
            for fd in saved:
                os.dup2(f.fileno(), fd)
        sys.stdout = _terminal_stream(old[0], 1, saved[1])
        sys.stderr = _terminal_stream(old[1], 2, saved[2])
        yield
    finally:
        _flush_c_stdio()
        for stream, original in zip((sys.stdout, sys.stderr), old):
            stream.flush()
            if stream is not original:
                stream.close()
        sys.stdout, sys.stderr = old
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)


def reconstruct(images: Path, work: Path, options: SfmOptions, source: Path | None = None) -> SfmResult:
    """Run SfM on every image of ``images`` (work files under ``work``); the largest model is kept. Errors name
    ``source`` (what the user gave; by default ``images``).

    Raises:
        ProcessError: too few images, or fewer than ``min_registered`` of them registered (saying how many, and
            what to try).
    """
    label = source if source is not None else images
    names = sorted(p.name for p in images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if len(names) < 3:
        raise ProcessError(f"{label}: {len(names)} image(s); structure-from-motion needs at least 3")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    # the whole log (INFO): it goes to a file, or to the terminal when asked for
    native = contextlib.nullcontext() if options.verbose else native_output_to(work / "colmap.log")
    with _colmap_log_level(0), native:
        return _run(images, work, options, names, label)


def _run(images: Path, work: Path, options: SfmOptions, names: list[str], label: Path) -> SfmResult:
    """The four stages of :func:`reconstruct`."""
    import pycolmap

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
            f"{label}: only {n_reg} of {len(names)} images registered{parts} (need "
            f"{options.min_registered:.0%}); try: more overlap between views and sharper images (video: a larger "
            f"--num-frames), --matching {hint}, --camera-model SIMPLE_RADIAL, or lower --min-registered "
            f"(--verbose shows COLMAP's log)")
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
