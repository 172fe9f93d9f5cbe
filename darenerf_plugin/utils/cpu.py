"""What this CPU can do, read from the operating system (Linux's /proc/cpuinfo; nothing elsewhere)."""

from __future__ import annotations

import functools
from pathlib import Path


@functools.lru_cache(maxsize=1)
def bf16_instructions() -> tuple[str, ...]:
    """The CPU's bfloat16 instruction sets (AVX512-BF16, AMX), sorted; empty where it has none (bf16 matrix
    products are then emulated, several times slower than fp32) or where the system does not say."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    flags: set[str] = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags.update(f for f in line.split(":", 1)[1].split() if "bf16" in f or f.startswith("amx"))
    return tuple(sorted(flags))
