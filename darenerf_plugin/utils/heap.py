"""The CPU heap: keep freed buffers in the process for the next step instead of handing them back to the OS.

A training step or a rendered chunk allocates per-sample tensors of tens to hundreds of MB and frees them before
the next one. glibc serves an allocation above its mmap threshold (128 KiB, adapting upward to at most 32 MiB)
with a fresh mapping and unmaps it on free, so every step faults each of its pages in again, zero-filled by the
kernel. On a video run that was about half of a test render's time (1.1 M minor page faults and 3.7 s of system
time for two 128x96 frames; BENCHMARKS.md, "The CPU heap"). With the mmap and trim thresholds at
:data:`KEEP_BYTES`, buffers below that come from the heap and stay mapped when freed, and the next step reuses
them. The cost: the process keeps up to that much freed memory instead of returning it, which is the peak a step
reaches anyway.

Process-wide, so it is set where a command starts (the trainer, and rebuilding a run for evaluation or rendering).
Only glibc has these knobs (``mallopt``); elsewhere, or where the user tuned malloc through glibc's environment
variables, nothing is changed.
"""

from __future__ import annotations

import ctypes
import functools
import os
from typing import Literal

CpuHeap = Literal["keep", "system"]
"""``keep``: freed buffers below :data:`KEEP_BYTES` stay in the process; ``system``: the C library's defaults."""

# glibc's mallopt parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
KEEP_BYTES = 1 << 30
"""Allocations up to this size come from the heap, and up to this much freed memory at its top stays mapped."""
# glibc's documented defaults, restored by "system" after "keep" (its dynamic threshold stays off once set)
GLIBC_DEFAULT_BYTES = 128 * 1024
# environment variables through which a user tunes glibc's malloc: when set, theirs is the setting that counts
USER_TUNING_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")

_state: dict[str, str | None] = {"mode": None}


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(None)
    except (OSError, TypeError):  # TypeError: Windows has no process-global symbol table to open
        return None
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return None  # musl, macOS, ...: no mallopt thresholds to set
    return libc


def user_tuned() -> bool:
    """Whether the user tuned glibc's malloc through its environment (then it is left as they set it)."""
    return any(k in os.environ for k in USER_TUNING_ENV) or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", "")


def configure(mode: CpuHeap) -> str:
    """Apply ``mode`` to this process's heap; returns what holds now, in words (for logs and tests).

    Idempotent: the C library is only called when the mode changes.
    """
    if mode not in ("keep", "system"):
        raise ValueError(f"cpu heap mode must be 'keep' or 'system', got {mode!r}")
    libc = _glibc()
    if user_tuned() or libc is None:
        return current()
    # "system" in a process never set to "keep" has nothing to undo: glibc's own (dynamic) thresholds still hold
    if _state["mode"] != mode and not (mode == "system" and _state["mode"] is None):
        value = KEEP_BYTES if mode == "keep" else GLIBC_DEFAULT_BYTES
        ok = libc.mallopt(M_MMAP_THRESHOLD, value) and libc.mallopt(M_TRIM_THRESHOLD, value)
        mode = mode if ok else "refused"
    _state["mode"] = mode
    return current()


def current() -> str:
    """What holds for this process's heap now, in words (components.json, logs)."""
    if user_tuned():
        return "as tuned in the environment (MALLOC_* / GLIBC_TUNABLES)"
    if _glibc() is None:
        return "the C library's (no glibc mallopt here)"
    if _state["mode"] == "keep":
        return f"freed buffers up to {KEEP_BYTES >> 20} MiB kept for reuse (glibc mallopt)"
    if _state["mode"] == "refused":
        return "the C library's (mallopt refused the thresholds)"
    return "the C library's"
