"""The ``frames`` list of a transforms JSON (Blender / D-NeRF and nerfstudio share its shape)."""

from pathlib import Path
from typing import Any

from darenerf_plugin.errors import DataError


def frame_entries(meta: dict[str, Any], path: Path) -> list[tuple[int, dict[str, Any], str]]:
    """``(index, frame, file_path)`` of every frame of ``meta`` (read from ``path``); a missing or empty list, a
    frame that is not an object and a missing ``file_path`` are :class:`DataError` naming the field."""
    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise DataError(path, "frames", "missing or empty (expected a list of frames)")
    out = []
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise DataError(path, f"frames[{i}]", "each frame must be an object")
        rel = frame.get("file_path")
        if not isinstance(rel, str) or not rel:
            raise DataError(path, f"frames[{i}].file_path", "missing or not a string")
        out.append((i, frame, rel))
    return out
