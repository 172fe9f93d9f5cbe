"""Shared CLI plumbing: one-line errors with exit status 2, no tracebacks for user errors."""

from __future__ import annotations

import contextlib
import re
import sys
import warnings
from pathlib import Path
from collections.abc import Iterator

from darenerf_plugin import registry
from darenerf_plugin.errors import ConfigError, RunWarning, Terminated, UserError
from darenerf_plugin.utils.diskspace import human

_orig_format = warnings.formatwarning


def _format_warning(message, category, filename, lineno, line=None):  # noqa: ANN001
    if issubclass(category, (registry.PluginWarning, RunWarning)):
        return f"warning: {message}\n"
    return _orig_format(message, category, filename, lineno, line)


# how a failed allocation is worded: torch's CPU allocator ("DefaultCPUAllocator: can't allocate memory: you tried
# to allocate 80000000000 bytes"), CUDA's caching allocator ("CUDA out of memory. Tried to allocate 2.00 GiB") and
# numpy ("Unable to allocate 74.5 GiB for an array ...")
_ALLOCATION_FAILURE = re.compile(r"can't allocate memory|out of memory|unable to allocate", re.IGNORECASE)
_BYTES = re.compile(r"tried to allocate (\d+) bytes", re.IGNORECASE)
_SIZE = re.compile(r"(?:tried to|unable to) allocate ([\d.]+ [KMGTP]?i?B)\b", re.IGNORECASE)


def allocation_failure(exc: BaseException) -> str | None:
    """One line saying that an allocation failed and how much it asked for, or None when ``exc`` is not an
    allocation failure (torch reports one as a RuntimeError whose message spans lines of C++ source locations)."""
    text = str(exc)
    if not isinstance(exc, MemoryError) and not (isinstance(exc, RuntimeError) and _ALLOCATION_FAILURE.search(text)):
        return None
    where = "GPU memory" if "cuda" in text.lower() or type(exc).__name__ == "OutOfMemoryError" else "memory"
    exact, worded = _BYTES.search(text), _SIZE.search(text)
    size = human(int(exact.group(1))) if exact else worded.group(1) if worded else None
    return f"out of {where}" + (f": an allocation of {size} failed" if size else "")


@contextlib.contextmanager
def cli_errors(prog: str) -> Iterator[None]:
    """Turn user errors into ``prog: error: <one line>`` and an exit status (2; 3 for divergence)."""
    from darenerf_plugin.engine.distributed import RankLost, is_main_process
    from darenerf_plugin.engine.trainer import Interrupted
    from darenerf_plugin.errors import NonFiniteRender, TrainingDiverged

    warnings.formatwarning = _format_warning
    # under torchrun every rank raises the same error: rank 0 prints it (a lost rank is reported by whoever saw it)
    say = is_main_process()
    try:
        yield
    except UserError as exc:
        if say and not getattr(exc, "quiet", False):
            print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except (TrainingDiverged, RankLost, NonFiniteRender) as exc:
        if say or isinstance(exc, RankLost):
            print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except Interrupted as exc:
        if say:
            print(f"{prog}: {exc}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        raise SystemExit(143) from None
    except (MemoryError, RuntimeError) as exc:
        line = allocation_failure(exc)
        if line is None:
            raise
        print(f"{prog}: error: {line}", file=sys.stderr)
        raise SystemExit(2) from None
    except OSError as exc:  # the environment, not the code: disk full, read-only folder, vanished file
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{prog}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        raise SystemExit(2) from None


def run_dir_arg(path: str | Path) -> Path:
    run = Path(path)
    if not (run / "config.json").is_file():
        raise ConfigError(f"{run}: not a run folder (no config.json)")
    return run
