"""Frames of a video for structure-from-motion: a target count spread over the video, the sharpest of each stretch.

The video is decoded once, in order (PyAV through imageio's pyav plugin, as the video cache reads). Frame i belongs
to stretch floor(i * N / total); of each stretch the frame with the highest sharpness score is kept, so motion-
blurred frames are skipped where a sharper neighbour exists (ns-process-data samples evenly; COLMAP then fails on
the blurry ones). Sharpness is the variance of the Laplacian of the grey image (Pech-Pacheco et al. 2000), computed
on a copy at most 512 px wide so that the score does not depend on resolution noise.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from darenerf_plugin.errors import UserError
from darenerf_plugin.utils.progress import Progress


class ProcessError(UserError):
    """A capture cannot be processed (unreadable video or image, too few frames or images, no reconstruction)."""


def sharpness(img: np.ndarray) -> float:
    """Variance of the 4-neighbour Laplacian of the grey image (downscaled to <= 512 px wide)."""
    grey = img[..., :3].astype(np.float32).mean(-1) if img.ndim == 3 else img.astype(np.float32)
    step = max(1, grey.shape[1] // 512)
    g = grey[::step, ::step]
    lap = g[1:-1, :-2] + g[1:-1, 2:] + g[:-2, 1:-1] + g[2:, 1:-1] - 4 * g[1:-1, 1:-1]
    return float(lap.var())


def count_frames(video: Path) -> int:
    import av

    try:
        with av.open(str(video)) as container:
            stream = container.streams.video[0]
            n = stream.frames
            if not n and stream.duration and stream.average_rate:
                n = int(stream.duration * stream.time_base * stream.average_rate)
    except (av.error.FFmpegError, IndexError, OSError) as exc:
        raise ProcessError(f"{video}: cannot read the video ({exc})") from None
    return int(n or 0)


def extract_frames(video: Path, out: Path, num_frames: int, skip_blurry: bool = True) -> list[Path]:
    """Write about ``num_frames`` frames of ``video`` to ``out/frame_NNNNN.png``; returns the files written."""
    import imageio.v3 as iio

    if not video.is_file():
        raise ProcessError(f"{video}: video file is missing")
    if num_frames < 2:
        raise ProcessError(f"--num-frames must be >= 2, got {num_frames}")
    total = count_frames(video)
    if total == 0:  # no frame count in the header: count by decoding once
        total = sum(1 for _ in iio.imiter(video, plugin="pyav"))
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    best: tuple[float, np.ndarray] | None = None
    stretch = 0

    def flush() -> None:
        nonlocal best
        if best is not None:
            path = out / f"frame_{len(written) + 1:05d}.png"
            iio.imwrite(path, best[1][..., :3])
            written.append(path)
            best = None

    try:
        with Progress("read video frames", total, " frames") as bar:
            for i, frame in enumerate(iio.imiter(video, plugin="pyav")):
                seg = min(i * num_frames // max(total, i + 1), num_frames - 1)
                if seg != stretch:
                    flush()
                    stretch = seg
                if skip_blurry:
                    score = sharpness(frame)
                    if best is None or score > best[0]:
                        best = (score, frame)
                elif best is None:  # evenly spaced: the first frame of each stretch
                    best = (0.0, frame)
                bar.advance()
            flush()
    except (OSError, ValueError, RuntimeError) as exc:
        if not written:
            raise ProcessError(f"{video}: cannot decode the video ({type(exc).__name__}: {exc})") from None
    if len(written) < 2:
        raise ProcessError(f"{video}: only {len(written)} frame(s) could be read; need at least 2")
    return written
