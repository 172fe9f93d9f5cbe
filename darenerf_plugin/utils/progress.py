"""Progress for long work (rendering, evaluation, export, caches, precomputes, builds), as the training bar does.

On a terminal a rich progress bar with elapsed time and ETA; in a log (stderr not a terminal) one line at about
every tenth of the work with the count, elapsed seconds and ETA (after the first 5 s, and at the end), so batch logs show where a job is. ``quiet``
turns both off (the report tool drives many evaluations).
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_QUIET = False


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    """No progress output inside this block (nested work of a tool that reports on its own)."""
    global _QUIET
    old, _QUIET = _QUIET, True
    try:
        yield
    finally:
        _QUIET = old


class Progress:
    """A counted task: ``advance(n)`` as work completes; use as a context manager."""

    def __init__(self, description: str, total: int | None, unit: str = ""):
        self.description, self.total, self.unit = description, total, unit
        self.done = 0
        self._t0 = time.perf_counter()
        self._next_report = 0.1
        self._rich = None
        self._task = None
        self.enabled = not _QUIET
        self.tty = sys.stderr.isatty()

    def __enter__(self) -> "Progress":
        if self.enabled and self.tty:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._rich = RichProgress(TextColumn(f"[bold]{self.description}"), BarColumn(), MofNCompleteColumn(),
                                      TimeElapsedColumn(), TimeRemainingColumn(), transient=False)
            self._rich.__enter__()
            self._task = self._rich.add_task(self.description, total=self.total)
        return self

    def advance(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        if self._rich is not None:
            self._rich.update(self._task, completed=self.done)
            return
        if self.total and self.done / self.total + 1e-9 >= self._next_report:
            while self._next_report <= self.done / self.total + 1e-9:
                self._next_report += 0.1
            el = time.perf_counter() - self._t0
            if el < 5.0 and self.done < self.total:  # short work needs no log lines
                return
            eta = el / self.done * (self.total - self.done)
            print(f"  {self.description}: {self.done}/{self.total}{self.unit}  {el:.0f} s elapsed, "
                  f"ETA {eta:.0f} s", file=sys.stderr, flush=True)

    def __exit__(self, *exc) -> None:  # noqa: ANN002
        if self._rich is not None:
            self._rich.__exit__(*exc)


def track(items: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate ``items`` with a progress bar (or log lines)."""
    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    with Progress(description, total) as bar:
        for item in items:
            yield item
            bar.advance()


def status(message: str) -> None:
    """A one-line notice of work that cannot be counted (e.g. a native-kernel build), unless quiet."""
    if not _QUIET:
        print(f"  {message}", file=sys.stderr, flush=True)
