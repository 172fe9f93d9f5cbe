"""Image files as every dataparser reads them: one header check and one decoder, so all formats agree.

Each image mode Pillow opens is either decoded to uint8 RGB / RGBA the way it is meant, or refused with a
:class:`~darenerf_plugin.errors.DataError` naming the file and the mode:

=========================  ======================================================================================
L, 1                        grey -> RGB
LA, La, PA                  grey / palette with alpha -> RGBA
P                           palette -> RGB, or RGBA when the palette has transparency (``tRNS``): dropping it
                            would turn the transparent pixels into their (usually black) palette colour
RGB, RGBX, YCbCr            RGB
RGBA, RGBa                  RGBA (straight alpha)
I;16*, I (PNG)              16-bit grey -> 8 bits (v / 257, rounded) -> RGB
CMYK, F, I (32-bit), LAB,   refused: no exact conversion to display RGB without a colour profile / value range
HSV, ...
=========================  ======================================================================================

Refused as well: an EXIF orientation other than "upright" (poses come from tools that disagree on whether to apply
it, so either choice may silently mismatch the cameras), several frames in one file (APNG, GIF, TIFF pages), and
a header claiming more than ``MAX_PIXELS`` pixels, checked before anything is allocated or decoded (a
decompression bomb declares gigapixels in a few bytes).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from darenerf_plugin.errors import DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
"""File extensions the dataparsers look for where a format lists a folder or names an image without one."""

MAX_PIXELS = 2**27
"""Largest image accepted (134 M pixels, e.g. 16384 x 8192; NeRF datasets stay below 16 M)."""

_CHANNELS = {"1": 3, "L": 3, "LA": 4, "La": 4, "PA": 4, "RGB": 3, "RGBX": 3, "YCbCr": 3, "RGBA": 4, "RGBa": 4,
             "I;16": 3, "I;16L": 3, "I;16B": 3, "I;16N": 3}
_EXIF_ORIENTATION = 0x0112


@dataclasses.dataclass(frozen=True)
class ImageLayout:
    """What an image file decodes to: ``width`` x ``height`` pixels of ``channels`` (3 or 4) uint8 channels."""

    width: int
    height: int
    channels: int
    mode: str


def _check_size(im, path: Path, field: str) -> None:
    w, h = im.size
    if w < 1 or h < 1:
        raise DataError(path, field, f"image header claims {w}x{h} pixels")
    if w * h > MAX_PIXELS:
        raise DataError(path, field, f"image header claims {w}x{h} pixels (over {MAX_PIXELS}); refused before "
                                     "decoding")


def _layout(im, path: Path, field: str) -> ImageLayout:
    _check_size(im, path, field)
    w, h = im.size
    frames = getattr(im, "n_frames", 1)
    if frames != 1:
        raise DataError(path, field, f"the file holds {frames} frames; expected one image")
    try:
        orientation = im.getexif().get(_EXIF_ORIENTATION, 1)
    except Exception:  # a damaged EXIF block: the pixels may still be fine, the decoder will tell
        orientation = 1
    if orientation not in (1, None):
        raise DataError(path, field, f"EXIF orientation {orientation} (rotated or mirrored): camera poses may have "
                                     "been computed on the stored or on the rotated pixels; save the image upright "
                                     "without the orientation tag")
    mode = im.mode
    if mode == "P":
        channels = 4 if "transparency" in im.info else 3
    elif mode == "I" and im.format == "PNG":  # Pillow opens some 16-bit grey PNGs as 32-bit "I"
        channels = 3
    else:
        channels = _CHANNELS.get(mode)
    if channels is None:
        raise DataError(path, field, f"unsupported image mode {mode} (expected grey, palette, RGB or RGBA, 8 or 16 "
                                     "bits); convert it to RGB(A)")
    return ImageLayout(w, h, channels, mode)


def _open(path: Path, field: str):
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # our own limit applies, with a line
            return Image.open(path)
    except FileNotFoundError:
        raise DataError(path, field, "image file is missing") from None
    except IsADirectoryError:
        raise DataError(path, field, "is a directory, not an image file") from None
    except Image.DecompressionBombError as exc:
        raise DataError(path, field, f"refused before decoding: {exc}") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise DataError(path, field, f"not a readable image ({why})") from None


def image_layout(path: Path, field: str) -> ImageLayout:
    """What ``path`` will decode to, read from its header only (nothing is decoded or allocated)."""
    with _open(path, field) as im:
        return _layout(im, path, field)


def read_image(path: Path, field: str) -> np.ndarray:
    """Decode ``path`` to uint8 (H, W, 3 | 4) as the module docstring says (RGBA is straight alpha)."""
    from PIL import Image

    with _open(path, field) as im:
        _check_size(im, path, field)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                # decode before the layout reads the EXIF block: for a PNG, Pillow reads it by decoding the whole
                # image, and a decode error there (swallowed, as a damaged EXIF block may sit beside good pixels)
                # would leave a half-decoded image that a later load() returns without a word
                im.load()
                layout = _layout(im, path, field)
                mode = im.mode
                if mode.startswith("I"):  # 16-bit grey (I;16*, or I from PNG) -> 8 bits, rounded
                    grey = np.asarray(im, dtype=np.float64)
                    if mode != "I;16" and mode.startswith("I;16"):
                        grey = np.asarray(im.convert("I"), dtype=np.float64)
                    g8 = np.clip(np.floor(grey / 257.0 + 0.5), 0, 255).astype(np.uint8)
                    return np.repeat(g8[..., None], 3, axis=2)
                target = "RGBA" if layout.channels == 4 else "RGB"
                out = np.asarray(im if mode == target else im.convert(target))
        except (OSError, ValueError, SyntaxError, EOFError) as exc:
            raise DataError(path, field, f"cannot decode image ({type(exc).__name__}: {exc})") from None
    if out.shape != (layout.height, layout.width, layout.channels) or out.dtype != np.uint8:
        raise DataError(path, field, f"decoded to {out.dtype} {out.shape}, the header says "
                                     f"{layout.width}x{layout.height}x{layout.channels}")
    return np.ascontiguousarray(out)
