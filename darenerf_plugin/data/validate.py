"""Validation helpers shared by dataparsers (each raises a DataError naming the file and the field)."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from darenerf_plugin.errors import DataError, RunWarning


def check_rigid(m: np.ndarray, path: Path, field: str, tol: float = 1e-3) -> None:
    """Check that a 3x4 or 4x4 matrix is a finite rigid motion (rotation with det +1, translation).

    A tolerance of 1e-3 accepts the float32 round-off of exported poses but rejects scaled or sheared matrices,
    which would silently stretch the rays.
    """
    if not np.all(np.isfinite(m)):
        raise DataError(path, field, "holds NaN or infinity")
    if m.shape == (4, 4) and not np.allclose(m[3], [0, 0, 0, 1], atol=tol):
        raise DataError(path, field, f"last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = np.asarray(m[:3, :3], dtype=np.float64)
    big = float(np.abs(r).max())
    if big > 1 + tol:  # before R^T R, which would overflow for such entries
        raise DataError(path, field, f"not a rigid motion: rotation part is not orthonormal (an entry of "
                                     f"magnitude {big:.3g}; a rotation's are at most 1)")
    err = np.abs(r.T @ r - np.eye(3)).max()
    if err > tol:
        raise DataError(path, field, f"not a rigid motion: rotation part is not orthonormal (|R^T R - I| = {err:.3g})")
    if np.linalg.det(r) < 0:
        raise DataError(path, field, "not a rigid motion: rotation part is a reflection (det < 0)")


def image_header(path: Path, field: str) -> tuple[int, int, int]:
    """(width, height, channels) an image file decodes to, read from its header only (see
    :mod:`darenerf_plugin.data.image_files` for the modes accepted and refused)."""
    from darenerf_plugin.data.image_files import image_layout

    layout = image_layout(path, field)
    return layout.width, layout.height, layout.channels


def common_image_header(files: list[Path], fields: list[str]) -> tuple[int, int, int]:
    """(width, height, channels) shared by every image of a split: one that differs in size, or in having alpha,
    is a DataError naming it and what the split's other images have (every format's images are batched at one
    size). The odd image is the one against the majority, not against the first: a split whose first image is the
    odd one names that image, not the second."""
    from collections import Counter

    headers = [image_header(file, field) for file, field in zip(files, fields)]
    for what, key in (("size", lambda h: h[:2]), ("alpha", lambda h: h[2] == 4)):
        counts = Counter(key(h) for h in headers)
        if len(counts) == 1:
            continue
        common, n_common = counts.most_common(1)[0]
        i = next(i for i, h in enumerate(headers) if key(h) != common)
        example = files[next(j for j, h in enumerate(headers) if key(h) == common)].name
        w, h, c = headers[i]
        others = f"{n_common} of the {len(files)} images (e.g. {example})"
        if what == "size":
            raise DataError(files[i], fields[i], f"image is {w}x{h} but {others} are {common[0]}x{common[1]}")
        have = "have an alpha channel" if common else "have no alpha channel"
        raise DataError(files[i], fields[i], f"image has {c} channels but {others} {have}")
    return headers[0]


def read_json_object(path: Path) -> dict:
    """A dataset's JSON file whose top level is an object (bad encoding, syntax or nesting: a DataError)."""
    import json

    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(path, None, "file is missing") from None
    except UnicodeDecodeError:
        raise DataError(path, None, "not a text file (expected UTF-8 JSON)") from None
    except OSError as exc:
        raise DataError(path, None, f"cannot read ({exc.strerror or exc})") from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(path, None, f"not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except RecursionError:
        raise DataError(path, None, "not valid JSON here: nested too deeply") from None
    if not isinstance(meta, dict):
        raise DataError(path, None, "top level must be a JSON object")
    return meta


def repeats(keys: list) -> list[tuple[int, int]]:
    """(first position, later position) of every key that occurs again in ``keys``, in order."""
    seen: dict = {}
    out = []
    for j, key in enumerate(keys):
        if key in seen:
            out.append((seen[key], j))
        else:
            seen[key] = j
    return out


def check_unique_images(files: list[Path], frames: list[int], poses: list[np.ndarray], path: Path) -> None:
    """Refuse two frames of one transforms JSON that name the same image file with two poses; warn of repeats
    with one pose.

    Args:
        files: each frame's image file, resolved (so ``./train/r_0`` and ``train/r_0.png`` are one file).
        frames: each frame's index in the JSON's ``frames`` list.
        poses: each frame's camera-to-world matrix.
        path: the JSON file.

    With two poses the frames contradict each other (one image cannot be seen from two cameras). With one they
    only train that view more often than the others: a warning, and the frames are kept as the file lists them.
    """
    same = []
    for a, b in repeats(files):
        shown = os.path.relpath(files[a], Path(path).resolve().parent)
        if not np.allclose(poses[a], poses[b], atol=1e-6):
            raise DataError(path, f"frames[{frames[b]}].file_path",
                            f"names the same image as frames[{frames[a]}] ({shown}) with another transform_matrix: "
                            "one image cannot have two camera poses")
        same.append((a, b, shown))
    if same:
        a, b, shown = same[0]
        more = f" (and {len(same) - 1} more repeats)" if len(same) > 1 else ""
        warnings.warn(f"{path} [frames[{frames[b]}].file_path]: names the same image as frames[{frames[a]}] "
                      f"({shown}) with the same pose{more}: that view trains more often than the others",
                      RunWarning, stacklevel=2)
