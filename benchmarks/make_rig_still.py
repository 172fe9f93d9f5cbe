"""Not a benchmark: one instant of a multi-view video rig written as an LLFF scene, to check a static default on.

A Plenoptic-layout folder (``camNN.mp4`` + ``poses_bounds.npy``) holds, frame by frame, a static forward-facing
capture: the same cameras, poses and depth bounds at every instant. This writes frame ``--frame`` of every video
as ``images/imageNNN.png`` (the videos in name order, the order of the rows of ``poses_bounds.npy``) beside a copy
of ``poses_bounds.npy``: the LLFF layout ``darenerf-train --data OUT`` reads with ``dataparsers/llff`` (every 8th
image held out, so with fewer than 9 cameras only the first, ``cam00``, the Plenoptic test camera). The frames
are decoded as the Plenoptic parser decodes them (``darenerf_plugin.data.video_cache.decode_frames``).

Usage::

    python benchmarks/make_rig_still.py --data ../shared/data/plenoptic/kitchen --frame 0 --output outputs/kitchen-still
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import imageio.v3 as iio

from darenerf_plugin.data.video_cache import decode_frames


def write_still(data: Path, frame: int, output: Path) -> list[Path]:
    """Write frame ``frame`` of every ``camNN.mp4`` of ``data`` and its ``poses_bounds.npy`` as an LLFF scene
    under ``output``; returns the images written."""
    videos = sorted(data.glob("cam[0-9]*.mp4"))
    if not videos:
        raise SystemExit(f"{data}: holds no camNN.mp4 videos")
    if not (data / "poses_bounds.npy").is_file():
        raise SystemExit(f"{data}: has no poses_bounds.npy")
    images = output / "images"
    images.mkdir(parents=True, exist_ok=True)
    written = []
    for i, video in enumerate(videos):
        (rgb,) = decode_frames(video, frame, 1)
        path = images / f"image{i:03d}.png"
        iio.imwrite(path, rgb)
        written.append(path)
    shutil.copyfile(data / "poses_bounds.npy", output / "poses_bounds.npy")
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="Plenoptic-layout folder (camNN.mp4, poses_bounds.npy)")
    parser.add_argument("--frame", type=int, default=0, help="frame index of every video (0 = the first)")
    parser.add_argument("--output", type=Path, required=True, help="folder of the LLFF scene to write")
    args = parser.parse_args()
    written = write_still(args.data, args.frame, args.output)
    print(f"{len(written)} images of frame {args.frame} and poses_bounds.npy -> {args.output}")


if __name__ == "__main__":
    main()
