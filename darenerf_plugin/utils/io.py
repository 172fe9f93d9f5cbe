"""File helpers: atomic writes and dataset path confinement."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from collections.abc import Callable
from typing import IO

from darenerf_plugin.errors import DataError, FileError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write a file so that readers see either the old or the complete new content, never a torn file.

    The data go to a temporary file in the same folder, are flushed and fsync'ed, and the file is renamed over
    ``path`` (``os.replace`` is atomic on POSIX and Windows). A crash at any point leaves ``path`` untouched.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise FileError(path, None, f"cannot write ({exc.strerror or exc})") from None
    try:
        os.fchmod(fd, 0o644 & ~_umask())  # mkstemp creates 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        os_error = _os_error_in(exc)
        if os_error is not None:  # disk full, quota, file-size limit: the old content is still in place
            raise FileError(path, None, f"cannot write ({os_error.strerror or os_error}); its previous content is "
                                        "unchanged") from None
        raise
    try:  # make the rename itself durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass


def _os_error_in(exc: BaseException | None) -> OSError | None:
    """The OSError behind ``exc`` (writers such as torch.save re-raise a failed write as another type)."""
    seen = 0
    while exc is not None and seen < 10:
        if isinstance(exc, OSError):
            return exc
        exc, seen = exc.__cause__ or exc.__context__, seen + 1
    return None


def atomic_write_text(path: Path, text: str) -> None:
    """Atomically write ``text`` (UTF-8) to ``path``."""
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


NAME_MAX = 255
PATH_MAX = 4096


def confined_path(root: Path, relative: str, source: Path, field: str) -> Path:
    """Resolve ``relative`` inside the dataset folder ``root``, refusing paths that leave it.

    The one confinement rule of every format (file names in a JSON or a COLMAP model, files listed in a folder):

    Args:
        root: the dataset folder.
        relative: a path read from a dataset file (e.g. a ``file_path`` in transforms.json).
        source: the file the path was read from (for the error message).
        field: the field that held it (for the error message).

    Raises:
        DataError: for absolute paths, paths with NUL or control characters, names too long for the file
            system, symlink loops, and ``..`` components or symlinks that resolve outside ``root``.
    """
    root_resolved = Path(root).resolve()
    if any(ord(c) < 32 for c in relative):
        raise DataError(source, field, f"path {relative!r} holds NUL or control characters")
    candidate = Path(relative)
    if len(relative.encode("utf-8", "surrogateescape")) > PATH_MAX or any(
            len(part.encode("utf-8", "surrogateescape")) > NAME_MAX for part in candidate.parts):
        raise DataError(source, field, f"path of {len(relative)} characters has a name longer than the file "
                                       f"system allows ({NAME_MAX} bytes per name, {PATH_MAX} in all)")
    if candidate.is_absolute():
        raise DataError(source, field, f"absolute path {relative!r} is not allowed; paths must stay in {root}")
    try:
        resolved = (root_resolved / candidate).resolve()
    except (RuntimeError, OSError, ValueError) as exc:  # RuntimeError: a symlink loop (Python < 3.13)
        why = "a symlink loop" if isinstance(exc, RuntimeError) or getattr(exc, "errno", None) == 40 else exc
        raise DataError(source, field, f"path {relative!r} cannot be resolved ({why})") from None
    if resolved != root_resolved and root_resolved not in resolved.parents:
        raise DataError(source, field, f"path {relative!r} leaves the dataset folder {root}")
    return resolved


def list_confined(root: Path, folder: Path, field: str, keep: Callable[[str], bool]) -> list[Path]:
    """The entries of ``folder`` (inside the dataset ``root``) whose name passes ``keep``, sorted, each checked by
    :func:`confined_path`: a link in an image or video folder may not lead out of the dataset, as a file name in a
    JSON may not.

    Raises:
        DataError: the folder cannot be read, or an entry leaves the dataset.
    """
    try:
        entries = sorted(p for p in Path(folder).iterdir() if keep(p.name))
    except OSError as exc:
        raise DataError(folder, field, f"cannot list the folder ({exc.strerror or exc})") from None
    root = Path(root)
    for p in entries:
        try:
            rel = str(p.relative_to(root))
        except ValueError:
            rel = str(p)
        confined_path(root, rel, folder, f"{field} {p.name}")
    return entries
