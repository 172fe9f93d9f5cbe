"""``darenerf-process images DIR --output OUT`` / ``darenerf-process video FILE --output OUT``: from a folder of photos
or a video to a dataset (LLFF and nerfstudio form) with pycolmap structure-from-motion, as ns-process-data does."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Union

import tyro

from darenerf_plugin.cli.common import cli_errors
from darenerf_plugin.configs.checks import at_least, check_config
from darenerf_plugin.process.inputs import IMAGE_SUFFIXES, MIN_IMAGES, check_images, image_files
from darenerf_plugin.process.sfm import CameraModel, Matching

PROG = "darenerf-process"


@dataclasses.dataclass
class _Common:
    output: Path
    """Dataset folder to write (images/, images_N/, sparse/0, poses_bounds.npy, transforms.json, sparse_pc.ply;
    the SfM work files in colmap/). Must be empty or absent."""
    camera_model: CameraModel = "OPENCV"
    """COLMAP camera model shared by all images: SIMPLE_PINHOLE, PINHOLE (no distortion), SIMPLE_RADIAL, OPENCV
    (k1, k2, p1, p2; ns-process-data's default). Models with distortion are undistorted to PINHOLE."""
    matching: Matching = "exhaustive"
    """Feature matching: exhaustive (every pair; best up to a few hundred images) or sequential (neighbours in
    name order plus loop detection; for video frames)."""
    min_registered: float = 0.9
    """Stop with an error when the largest model registers fewer than this fraction of the images."""
    max_image_size: int = 3200
    """SIFT runs on images downscaled to at most this many pixels on the longer side."""
    num_downscales: int = 3
    """Write images_2/, images_4/, ... up to 2^N (factors that leave at least 16 px)."""
    threads: int = -1
    """CPU threads of COLMAP (-1: all)."""
    gpu: bool = False
    """Run SIFT and matching on the GPU (needs a CUDA build of pycolmap)."""
    seed: int = 0
    """Seed of COLMAP's random sampling (RANSAC, view selection) so that a run can be repeated; -1 draws one from
    the clock (COLMAP's own default). Multi-threaded bundle adjustment can still differ in the last digits."""
    verbose: bool = False
    """Show COLMAP's own log (and its image decoders' messages) in the terminal; otherwise it goes to
    colmap/sfm/colmap.log in the output folder."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """Values that would fail only after the images were read, or silently write nothing."""
        if not 0 < self.min_registered <= 1:
            yield "min_registered", f"must be in (0, 1], got {self.min_registered}"
        yield from at_least("max_image_size", self.max_image_size, 16)
        yield from at_least("num_downscales", self.num_downscales, 0)
        if self.threads == 0 or self.threads < -1:
            yield "threads", f"must be -1 (all) or a thread count >= 1, got {self.threads}"


@dataclasses.dataclass
class Images(_Common):
    """Reconstruct a folder of photos of one scene."""

    data: Annotated[Path, tyro.conf.Positional] = tyro.MISSING
    """Folder of images (.png, .jpg)."""


@dataclasses.dataclass
class Video(_Common):
    """Sample a video's frames (the sharpest of each stretch) and reconstruct them."""

    data: Annotated[Path, tyro.conf.Positional] = tyro.MISSING
    """The video file."""
    num_frames: int = 300
    """Frames to keep, spread evenly over the video (ns-process-data's num_frames_target)."""
    skip_blurry: bool = True
    """Keep the sharpest frame of each stretch (variance of the Laplacian) instead of its first."""

    def problems(self) -> Iterator[tuple[str, str]]:
        yield from super().problems()
        yield from at_least("num_frames", self.num_frames, MIN_IMAGES)


Command = Union[Annotated[Images, tyro.conf.subcommand("images")], Annotated[Video, tyro.conf.subcommand("video")]]


def main(args: Images | Video) -> Path:
    """Validate the input, then process it (a failed reconstruction removes the output folder it created)."""
    from darenerf_plugin.process.frames import ProcessError

    check_config(args)
    out = Path(args.output)
    if out.exists() and any(out.iterdir()):
        raise ProcessError(f"{out}: output folder is not empty (choose a new one)")
    if isinstance(args, Video):
        if not args.data.is_file():
            raise ProcessError(f"{args.data}: video file is missing")
    else:
        if not args.data.is_dir():
            raise ProcessError(f"{args.data}: image folder is missing")
        files = image_files(args.data)
        if not files:
            raise ProcessError(f"{args.data}: holds no images ({', '.join(IMAGE_SUFFIXES)})")
        if len(files) < MIN_IMAGES:
            raise ProcessError(f"{args.data}: {len(files)} image(s); structure-from-motion needs at least "
                               f"{MIN_IMAGES}")
        check_images(files, args.threads)
    created = not out.exists()
    try:
        return _process(args, out)
    except ProcessError:  # a capture that does not reconstruct leaves nothing behind (the folder was empty)
        if created:
            shutil.rmtree(out, ignore_errors=True)
        else:
            for child in out.iterdir():
                shutil.rmtree(child, ignore_errors=True) if child.is_dir() else child.unlink()
        raise


def _process(args: Images | Video, out: Path) -> Path:
    from darenerf_plugin.process.export import write_dataset
    from darenerf_plugin.process.frames import extract_frames
    from darenerf_plugin.process.sfm import SfmOptions, reconstruct

    t0 = time.perf_counter()
    work = out / "colmap"
    raw = work / "input"
    raw.mkdir(parents=True)
    if isinstance(args, Video):
        files = extract_frames(args.data, raw, args.num_frames, args.skip_blurry)
        print(f"  {len(files)} frames of {args.data} -> {raw}")
    else:
        for f in image_files(args.data):
            shutil.copyfile(f, raw / f.name)
    options = SfmOptions(camera_model=args.camera_model, matching=args.matching, min_registered=args.min_registered,
                         max_image_size=args.max_image_size, threads=args.threads, gpu=args.gpu,
                         seed=args.seed, verbose=args.verbose)
    # errors name what the user gave (the folder or the video), not the work copy, which a failure removes
    result = reconstruct(raw, work / "sfm", options, source=args.data)
    summary = write_dataset(result.model_dir, result.image_dir, out, args.num_downscales)
    summary.update(registered=result.registered, input_images=result.total, seconds=result.seconds,
                   total_seconds=time.perf_counter() - t0, camera_model=args.camera_model, matching=args.matching,
                   seed=args.seed)
    (out / "process.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"{result.registered} of {result.total} images registered, {summary['points']} points "
          f"({summary['total_seconds']:.0f} s) -> {out}")
    if summary["forward_facing"]:
        print(f"  train: darenerf-train darenerf --data {out}   (LLFF form, NDC rays; --format nerfstudio for the "
              "other form)")
    else:
        print(f"  the views span {summary['view_spread_deg']:.0f} degrees (not forward-facing): train with "
              f"darenerf-train darenerf --data {out} --format nerfstudio")
    return out


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(Command, prog=PROG, description="From a folder of photos or a video to a dataset, with "
                      "pycolmap structure-from-motion (features, matching, mapping, undistortion)."))


if __name__ == "__main__":
    entrypoint()
