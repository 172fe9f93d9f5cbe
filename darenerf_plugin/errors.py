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


class DataError(UserError):
    """A dataset file is missing, malformed or inconsistent.

    The message always names the file and the field (or frame) at fault.
    """

    def __init__(self, path: Path | str, field: str | None, problem: str):
        self.path = Path(path)
        self.field = field
        self.problem = problem
        where = f"{self.path}" + (f" [{field}]" if field else "")
        super().__init__(f"{where}: {problem}")


class ConfigError(UserError):
    """A configuration value is invalid or a saved config cannot be read."""


class MethodSceneMismatch(UserError):
    """The chosen method cannot serve this scene (e.g. a dynamic-only method on a static scene)."""


class TrainingDiverged(Exception):
    """Training stopped after too many consecutive non-finite steps (exit status 3)."""

    exit_code = 3


class NonFiniteRender(Exception):
    """A rendered evaluation image holds NaN or infinity (exit status 3, after the evaluation JSON is written)."""

    exit_code = 3
