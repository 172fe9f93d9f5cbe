"""Checks of the photos given to ``darenerf-process images``, made before anything is written.

Every image is decoded completely: COLMAP skips a file it cannot decode with a raw libpng / libjpeg line, and the
run then fails much later for lack of registered images, blaming the overlap between the views instead of the file.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from darenerf_plugin.data.image_files import IMAGE_SUFFIXES
from darenerf_plugin.process.frames import ProcessError
from darenerf_plugin.utils.progress import track

MIN_IMAGES = 3
PROGRESS_FROM = 50
"""Folders of fewer images decode in a second or two: no progress line then, so that a bad file gives one line."""
MAX_PIXELS = 2**28
"""Largest photo decoded (268 M pixels, e.g. 16384 x 16384): above the largest phone sensors (200 MP), which
Pillow's own decompression-bomb limit (179 M pixels) would refuse."""


def image_files(folder: Path) -> list[Path]:
    """The images of ``folder`` that the reconstruction reads, in name order."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


@contextlib.contextmanager
def _pixel_limit(pixels: int) -> Iterator[None]:
    """Pillow refuses images over twice its MAX_IMAGE_PIXELS (a module-wide setting) while opening them."""
    from PIL import Image

    old, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, pixels // 2
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            yield
    finally:
        Image.MAX_IMAGE_PIXELS = old


def decode_problem(path: Path) -> str | None:
    """Why ``path`` does not decode completely, or None. The pixels are decoded first (truncation, damaged
    compressed data), then the structure is verified (PNG chunk checksums, which decoding does not check)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.load()
        with Image.open(path) as im:
            im.verify()
    except Exception as exc:  # Pillow raises many types (OSError, SyntaxError, ValueError, struct.error...)
        return str(exc) or type(exc).__name__
    return None


def check_images(files: list[Path], threads: int = -1) -> None:
    """Decode every image; the first that fails is a ProcessError naming it (and how many others fail)."""
    workers = max(1, min(8, os.cpu_count() or 1, threads if threads > 0 else 8))
    with _pixel_limit(MAX_PIXELS), ThreadPoolExecutor(workers) as pool:  # Pillow decodes without the GIL
        results = pool.map(decode_problem, files)
        if len(files) >= PROGRESS_FROM:
            results = track(results, "check images", total=len(files))
        problems = list(results)
    bad = [(f, why) for f, why in zip(files, problems) if why is not None]
    if not bad:
        return
    more = ""
    if len(bad) > 1:
        names = ", ".join(f.name for f, _ in bad[1:6]) + (", ..." if len(bad) > 6 else "")
        more = f"; {len(bad) - 1} more cannot be decoded either ({names})"
    raise ProcessError(f"{bad[0][0]}: cannot decode the image ({bad[0][1]}){more}")
