"""Config checks run before anything is read or written: a value that can only produce garbage is refused at start.

Two rules cover the whole config tree, including plugins' own configs:

* every float (alone or inside a tuple/list) must be finite: a NaN or infinite learning rate, loss weight or bound
  never trains anything useful, and would only be noticed after the run has written checkpoints;
* a config dataclass may define ``problems(self) -> Iterable[tuple[str, str]]`` yielding ``(field, message)`` for its
  own constraints (``("eval_chunk", "must be >= 1, got 0")``); the checker names the flag, so plugins write no
  message plumbing.

Errors name the command-line flag (``--optim.lr-grid``), which is also the key path in a saved config.json.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator
from typing import Any

from darenerf_plugin.errors import ConfigError


def flag(path: Iterable[str]) -> str:
    """``("optim", "lr_grid")`` -> ``--optim.lr-grid``."""
    return "--" + ".".join(p.replace("_", "-") for p in path)


def _non_finite(value: Any, path: tuple[str, ...]) -> Iterator[tuple[tuple[str, ...], Any]]:
    if isinstance(value, float) and not math.isfinite(value):
        yield path, value
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _non_finite(v, path)


def config_problems(cfg: Any, path: tuple[str, ...] = ()) -> Iterator[str]:
    """Every problem of ``cfg`` and its nested configs, as one line each (flag first)."""
    if not (dataclasses.is_dataclass(cfg) and not isinstance(cfg, type)):
        return
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        for where, bad in _non_finite(value, (*path, f.name)):
            yield f"{flag(where)} must be a finite number, got {bad}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from config_problems(value, (*path, f.name))
    own = getattr(cfg, "problems", None)
    if callable(own):
        for name, message in own():
            yield f"{flag((*path, name))} {message}"


def check_config(cfg: Any) -> None:
    """Raise a :class:`ConfigError` naming the first bad flag of ``cfg`` (and how many others are bad)."""
    problems = list(config_problems(cfg))
    if problems:
        more = f" (and {len(problems) - 1} more: {'; '.join(problems[1:3])}{' ...' if len(problems) > 3 else ''})"
        raise ConfigError(problems[0] + (more if len(problems) > 1 else ""))


def at_least(name: str, value: float | int, low: float | int) -> Iterator[tuple[str, str]]:
    """``(name, "must be >= low, got value")`` when ``value < low`` (helper for ``problems`` methods)."""
    if value < low:
        yield name, f"must be >= {low}, got {value}"


def ray_chunk(name: str, value: int) -> Iterator[tuple[str, str]]:
    """A rendering chunk must be -1 (automatic: ``Model.render_chunk``) or a ray count (helper for ``problems``)."""
    if value != -1 and value < 1:
        yield name, f"must be -1 (automatic) or a ray count >= 1, got {value}"


def port(name: str, value: int) -> Iterator[tuple[str, str]]:
    """A TCP port: 1..65535 (helper for ``problems``; a bad one would fail in the server's thread, after start)."""
    if not 1 <= value <= 65535:
        yield name, f"must be a TCP port in 1..65535, got {value}"
