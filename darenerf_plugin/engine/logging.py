"""Run logging: progress bar, metrics.jsonl, events.log, TensorBoard and components.json."""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from pathlib import Path
from collections.abc import Iterator
from typing import Any

from darenerf_plugin.errors import FileError
from darenerf_plugin.utils.io import atomic_write_text


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class _Bar:
    def __init__(self, progress: Any, task: Any, total: int):
        self.progress, self.task, self.total = progress, task, total
        self._last = 0.0

    def update(self, step: int, scalars: dict[str, float]) -> None:
        if self.progress is None:
            return
        now = time.perf_counter()
        if now - self._last < 0.2 and step != self.total:
            return
        self._last = now
        self.progress.update(self.task, completed=step,
                             info=f"loss {scalars['loss']:.4f}  psnr {scalars['train_psnr']:.2f}  "
                                  f"{scalars['rays_per_sec']:.0f} rays/s")


def _append(fh: Any, text: str) -> None:
    """Append a line; a full disk names the file (one line at the CLI) instead of a bare OSError."""
    try:
        fh.write(text)
    except OSError as exc:
        raise FileError(fh.name, None, f"cannot write ({exc.strerror or exc})") from None


def final_logged(run: Path, step: int) -> bool:
    """Whether metrics.jsonl holds the final evaluation of ``step`` (a line cut short by a crash is skipped)."""
    try:
        lines = (run / "metrics.jsonl").read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return False
    for text in reversed(lines):
        try:
            line = json.loads(text)
        except json.JSONDecodeError:
            continue
        if isinstance(line, dict) and line.get("final") and line.get("step") == step:
            return True
    return False


def _open_log(path: Path) -> Any:
    """A log file opened to append lines; a last line cut short (a process killed while writing it, or a full disk)
    is ended first, so that the next line starts a line of its own and readers skip only the cut one."""
    fh = open(path, "a+b", buffering=0)
    if fh.tell() > 0:
        fh.seek(-1, 2)
        if fh.read(1) != b"\n":
            fh.write(b"\n")
    fh.close()
    return open(path, "a", buffering=1, encoding="utf-8")


class RunLogger:
    """Writes everything a run logs. ``quiet`` turns off console output (files are still written)."""

    def __init__(self, run: Path, quiet: bool = False):
        self.run = Path(run)
        self.quiet = quiet
        self.metrics = _open_log(self.run / "metrics.jsonl")
        self.events = _open_log(self.run / "events.log")
        self._tb = None
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run / "tensorboard"))
        except Exception as exc:  # tensorboard missing: log files still work
            self.event(0, f"TensorBoard disabled: {exc}")
        self._tty = sys.stderr.isatty()

    def _print(self, text: str) -> None:
        if not self.quiet:
            print(text, file=sys.stderr, flush=True)

    def components(self, components: list, config: Any) -> None:
        rows = [{"component": c.component, "choice": c.choice, "why": c.why} for c in components]
        atomic_write_text(self.run / "components.json", json.dumps(rows, indent=2) + "\n")
        self._print(f"[darenerf] {config.method_name} -> {self.run}")
        for r in rows:
            self._print(f"  {r['component']:<16} {r['choice']}" + (f"  ({r['why']})" if r["why"] else ""))

    def event(self, step: int, text: str) -> None:
        _append(self.events, f"{step}\t{text}\n")
        if self._tty or text.startswith(("resumed", "non-finite", "--resume")):
            self._print(f"  step {step}: {text}")

    def scalars(self, step: int, seconds: float, values: dict[str, Any]) -> None:
        line = {"step": step, "wall_seconds": round(seconds, 4), **{k: _clean(v) for k, v in values.items()}}
        _append(self.metrics, json.dumps(line) + "\n")
        if self._tb is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)) and v is not None and math.isfinite(v):
                    self._tb.add_scalar(k, v, step)
        if not self._tty and "loss" in values:
            msg = f"  step {step}: loss {values['loss']:.5f} psnr {values.get('train_psnr', float('nan')):.2f}"
            if values.get("test_psnr") is not None:
                msg += f" test psnr {values['test_psnr']:.2f}"
            self._print(msg)
        elif values.get("test_psnr") is not None:
            self._print(f"  step {step}: test psnr {values['test_psnr']:.2f} ({seconds:.0f} s of training)")

    @contextlib.contextmanager
    def progress(self, total: int, start: int) -> Iterator[_Bar]:
        if self.quiet or not self._tty:
            yield _Bar(None, None, total)
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        with Progress(TextColumn("[bold]train"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                      TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[info]}"),
                      transient=False) as progress:
            task = progress.add_task("train", total=total, completed=start, info="")
            yield _Bar(progress, task, total)

    def image(self, step: int, tag: str, img: Any) -> None:
        """A uint8 (H, W, 3) image in TensorBoard (nothing without TensorBoard)."""
        if self._tb is not None:
            self._tb.add_image(tag, img, step, dataformats="HWC")

    def close(self) -> None:
        self.metrics.close()
        self.events.close()
        if self._tb is not None:
            self._tb.close()


class NullLogger:
    """The logger of a non-zero rank under torchrun: rank 0 alone writes the run's logs."""

    def components(self, components: list, config: Any) -> None:
        pass

    def event(self, step: int, text: str) -> None:
        pass

    def scalars(self, step: int, seconds: float, values: dict[str, Any]) -> None:
        pass

    def image(self, step: int, tag: str, img: Any) -> None:
        pass

    @contextlib.contextmanager
    def progress(self, total: int, start: int) -> Iterator[_Bar]:
        yield _Bar(None, None, total)

    def close(self) -> None:
        pass
