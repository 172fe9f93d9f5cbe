"""Free-space checks before large writes (frame caches, importance weights, checkpoints).

A write that fills the disk midway leaves a torn temporary file and, worse, can starve the checkpoint that follows;
so each large file is sized first and refused with one line when the disk that will hold it cannot.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from darenerf_plugin.errors import UserError

# kept free beyond the file itself (file-system metadata, logs, the next small writes)
MARGIN_BYTES = 64 << 20


class DiskSpaceError(UserError):
    """Not enough free disk for a file about to be written."""


def human(n: int | float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def free_bytes(path: Path) -> int:
    """Free bytes on the disk that holds ``path`` (or its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def require_free(path: Path, need: int, what: str, hint: str = "") -> None:
    """Raise :class:`DiskSpaceError` unless ``need`` bytes (plus a margin) fit on the disk of ``path``.

    Args:
        path: the file (or folder) about to be written.
        need: its size in bytes.
        what: what it is, for the message (e.g. "the frame cache of cam01").
        hint: how to get out (e.g. which flag moves the folder).
    """
    free = free_bytes(path)
    if need + MARGIN_BYTES > free:
        raise DiskSpaceError(f"{path}: {what} needs {human(need)} but the disk holds only {human(free)} free"
                             + (f"; {hint}" if hint else ""))
