"""Inter-process locks that can never go stale: ``flock`` on a file that also records who holds it.

The kernel drops an ``flock`` when its holder exits in any way (SIGKILL and power loss included), so a lock left by
a killed process is free for the next one; the PID, host and start time written into the file only serve to name
the holder in messages. Where ``flock`` is not supported (some network file systems) the lock falls back to an
exclusive-create file whose PID is checked: a file naming a dead process on this host, or older than
``stale_seconds``, is taken over.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import time
from pathlib import Path


class LockHeld(Exception):
    """The lock is held by another process; ``holder`` is what its file says (``pid host since``), or ''."""

    def __init__(self, path: Path, holder: str):
        self.path = path
        self.holder = holder
        super().__init__(f"{path} is held by {holder or 'another process'}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def describe_holder(text: str) -> str:
    """``"1234 host 1700000000"`` -> ``"pid 1234 on host since 2023-11-14 22:13:20"`` (best effort)."""
    parts = text.split()
    if len(parts) < 3 or not parts[0].isdigit():
        return ""
    try:
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(parts[2])))
    except (ValueError, OverflowError, OSError):
        since = "?"
    return f"pid {parts[0]} on {parts[1]} since {since}"


class FileLock:
    """An exclusive lock on ``path`` (created if missing; never deleted, so no holder can race on its inode).

    Args:
        path: the lock file.
        stale_seconds: age after which an exclusive-create lock of a process that cannot be checked (another
            host) counts as stale; unused with ``flock``.
    """

    def __init__(self, path: Path, stale_seconds: float = 24 * 3600):
        self.path = Path(path)
        self.stale_seconds = stale_seconds
        self._fd: int | None = None
        self._exclusive_file = False

    @property
    def held(self) -> bool:
        return self._fd is not None

    def _stamp(self) -> bytes:
        return f"{os.getpid()} {socket.gethostname()} {time.time():.0f}\n".encode()

    def _read(self) -> str:
        try:
            return self.path.read_text(errors="replace").strip()
        except OSError:
            return ""

    def try_acquire(self) -> None:
        """Take the lock now or raise :class:`LockHeld` (``OSError`` when the file cannot be created)."""
        if self._fd is not None:
            return
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise LockHeld(self.path, describe_holder(self._read())) from None
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL):
                raise
            self._acquire_exclusive_file()
            return
        os.ftruncate(fd, 0)
        os.write(fd, self._stamp())
        self._fd = fd

    def _acquire_exclusive_file(self) -> None:
        marker = self.path.with_name(self.path.name + ".pid")
        for _ in range(2):
            try:
                fd = os.open(marker, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                text = marker.read_text(errors="replace") if marker.exists() else ""
                parts = text.split()
                same_host = len(parts) >= 2 and parts[1] == socket.gethostname()
                pid_dead = same_host and parts[0].isdigit() and not _pid_alive(int(parts[0]))
                try:
                    old = time.time() - marker.stat().st_mtime > self.stale_seconds
                except FileNotFoundError:
                    continue
                if pid_dead or old or not parts:
                    marker.unlink(missing_ok=True)  # stale: its holder is gone
                    continue
                raise LockHeld(self.path, describe_holder(text)) from None
            os.write(fd, self._stamp())
            self._fd = fd
            self._exclusive_file = True
            return
        raise LockHeld(self.path, describe_holder(self._read()))

    def acquire(self, timeout: float, poll: float = 0.1) -> None:
        """Wait up to ``timeout`` seconds for the lock; raise :class:`LockHeld` after that."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.try_acquire()
                return
            except LockHeld:
                if time.monotonic() >= deadline:
                    raise
                time.sleep(poll)

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        if self._exclusive_file:
            self.path.with_name(self.path.name + ".pid").unlink(missing_ok=True)
        else:
            try:
                os.ftruncate(fd, 0)  # no stale holder named once released
            except OSError:
                pass
        os.close(fd)

    def __del__(self) -> None:
        self.release()

    def __enter__(self) -> "FileLock":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
