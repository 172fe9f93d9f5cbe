"""A report's variants trained in turns (``darenerf-report --turns SECONDS``): one thread per variant, one training.

Trained one after the other, the variants of a report meet the machine at different hours: a CPU that runs 10 %
slower during one of them moves that variant's equal-time figures, and the step-cost ratios between variants, by
as much. In turns of a few training seconds, every variant meets the same drift. Only one thread runs at a time
(the others wait between two of their steps, outside the training clock, and that wait is not counted as their
overhead either). Each variant keeps its own trainer, all in memory at once, and its own seeded generators; its
planes are initialised when its first turn comes, from the seed the trainer sets: a variant trained in turns
computes what it computes alone, step for step (tested), and only the clock readings differ.
"""

from __future__ import annotations

import signal
import threading
import time


class Aborted(Exception):
    """Another variant failed: the report stops."""


class Turns:
    """Hands the machine to one variant at a time, in a fixed order, for ``seconds`` of training each."""

    def __init__(self, names: list[str], seconds: float):
        if seconds <= 0:
            raise ValueError(f"a turn must last > 0 s, got {seconds}")
        self.seconds = seconds
        self._active = list(names)
        self._current = self._active[0] if self._active else None
        self._cond = threading.Condition()
        self._aborted = False
        self._stopping = False
        self.stop_signal = signal.SIGINT  # what the trainers are told they were stopped by

    def wait(self, name: str) -> float:
        """Block until it is ``name``'s turn (at once when the report is stopping); returns the seconds waited."""
        t0 = time.perf_counter()
        with self._cond:
            self._cond.wait_for(lambda: self._aborted or self._stopping or self._current == name)
            if self._aborted and not self._stopping:
                raise Aborted("another variant of the report failed")
        return time.perf_counter() - t0

    @property
    def stopping(self) -> bool:
        return self._stopping

    @property
    def current(self) -> str | None:
        """The variant whose turn it is (None when all are done)."""
        return self._current

    def pass_on(self, name: str) -> None:
        """``name``'s turn is over: the next variant still training takes the machine."""
        with self._cond:
            if self._current == name and len(self._active) > 1:
                i = self._active.index(name)
                self._current = self._active[(i + 1) % len(self._active)]
                self._cond.notify_all()

    def finish(self, name: str) -> None:
        """``name`` is done (finished, stopped or failed): it leaves the rotation."""
        with self._cond:
            if name not in self._active:
                return
            i = self._active.index(name)
            self._active.remove(name)
            if self._current == name:
                self._current = self._active[i % len(self._active)] if self._active else None
            self._cond.notify_all()

    def abort(self) -> None:
        """A variant failed: every waiting variant raises :class:`Aborted`."""
        with self._cond:
            self._aborted = True
            self._cond.notify_all()

    def stop(self, signum: int = signal.SIGINT) -> None:
        """The report is interrupted (by ``signum``): every variant runs on at once to its next step, where it
        checkpoints and stops (its trainer is asked to)."""
        with self._cond:
            self.stop_signal = signum
            self._stopping = True
            self._cond.notify_all()
