"""User-facing errors.

Every problem caused by the user's input (a malformed dataset, a bad flag, an output folder that holds another run)
raises a :class:`UserError`. The command-line entry points turn it into one line on stderr and exit status 2, with
no traceback; library callers get a normal exception they can catch.
"""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """An error the user can fix; printed as one line by the CLI (exit status 2)."""

    exit_code = 2


class FileError(UserError):
    """A file (or folder) the user gave or a run holds is missing, malformed or cannot be read or written.

    The message always names the file and, where there is one, the field (or frame, or key) at fault:
    ``<path> [<field>]: <problem>``.
    """

    def __init__(self, path: Path | str, field: str | None, problem: str):
        self.path = Path(path) if not isinstance(path, Path) else path
        self.field = field
        self.problem = problem
        where = f"{_printable(str(self.path))}" + (f" [{_printable(field)}]" if field else "")
        super().__init__(f"{where}: {problem}")


def _printable(text: str, limit: int = 300) -> str:
    """A path or field as one short printable line (dataset files may hold NUL bytes, newlines, huge names)."""
    if text.isprintable() and len(text) <= limit:
        return text
    text = repr(text)[1:-1] if not text.isprintable() else text
    return text if len(text) <= limit else f"{text[:limit // 2]}...{text[-limit // 2:]} ({len(text)} characters)"


class DataError(FileError):
    """A dataset file is missing, malformed or inconsistent."""


class CheckpointError(FileError):
    """A checkpoint cannot be read, is not a darenerf checkpoint, or belongs to another run."""


class ConfigError(UserError):
    """A configuration value is invalid or a saved config cannot be read."""


class MethodSceneMismatch(UserError):
    """The chosen method cannot serve this scene (e.g. a dynamic-only method on a static scene)."""


class Terminated(BaseException):
    """SIGTERM arrived (raised by the console scripts' handler; a BaseException, so that no ``except Exception``
    swallows it). The CLI exits with 143 after one line."""

    exit_code = 143


class RunWarning(UserWarning):
    """Something the user should know that does not stop the command (printed as one ``warning:`` line)."""


class KernelWarning(RunWarning, RuntimeWarning):
    """The compiled CPU kernels: a fallback to PyTorch operations, or a leftover of a killed build cleared away
    (a RuntimeWarning to ``warnings`` filters, one ``warning:`` line at the command line like every RunWarning)."""


class TrainingDiverged(Exception):
    """Training stopped after too many consecutive non-finite steps (exit status 3)."""

    exit_code = 3


class NonFiniteRender(Exception):
    """A rendered evaluation image holds NaN or infinity (exit status 3, after the evaluation JSON is written)."""

    exit_code = 3
