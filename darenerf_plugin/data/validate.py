"""Validation helpers shared by dataparsers (each raises a DataError naming the file and the field)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from darenerf_plugin.errors import DataError


def check_rigid(m: np.ndarray, path: Path, field: str, tol: float = 1e-3) -> None:
    """Check that a 3x4 or 4x4 matrix is a finite rigid motion (rotation with det +1, translation).

    A tolerance of 1e-3 accepts the float32 round-off of exported poses but rejects scaled or sheared matrices,
    which would silently stretch the rays.
    """
    if not np.all(np.isfinite(m)):
        raise DataError(path, field, "holds NaN or infinity")
    if m.shape == (4, 4) and not np.allclose(m[3], [0, 0, 0, 1], atol=tol):
        raise DataError(path, field, f"last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    err = np.abs(r.T @ r - np.eye(3)).max()
    if err > tol:
        raise DataError(path, field, f"not a rigid motion: rotation part is not orthonormal (|R^T R - I| = {err:.3g})")
    if np.linalg.det(r) < 0:
        raise DataError(path, field, "not a rigid motion: rotation part is a reflection (det < 0)")


def image_header(path: Path, field: str) -> tuple[int, int, int]:
    """(width, height, channels) of an image file, read from its header only."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            w, h = im.size
            mode = im.mode
    except FileNotFoundError:
        raise DataError(path, field, "image file is missing") from None
    except (UnidentifiedImageError, OSError) as exc:
        raise DataError(path, field, f"not a readable image ({exc})") from None
    channels = {"RGBA": 4, "LA": 4, "RGB": 3, "L": 3, "P": 3, "I;16": 3, "I": 3}.get(mode)
    if mode == "P":
        channels = 3  # palette images may carry transparency; decoded as RGB(A) by imageio
    if channels is None:
        raise DataError(path, field, f"unsupported image mode {mode}")
    return w, h, channels
