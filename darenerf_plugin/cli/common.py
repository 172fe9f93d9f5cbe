"""Shared CLI plumbing: one-line errors with exit status 2, no tracebacks for user errors."""

from __future__ import annotations

import contextlib
import sys
import warnings
from pathlib import Path
from typing import Iterator

from darenerf_plugin import registry
from darenerf_plugin.errors import ConfigError, UserError

_orig_format = warnings.formatwarning


def _format_warning(message, category, filename, lineno, line=None):  # noqa: ANN001
    if issubclass(category, registry.PluginWarning):
        return f"warning: {message}\n"
    return _orig_format(message, category, filename, lineno, line)


@contextlib.contextmanager
def cli_errors(prog: str) -> Iterator[None]:
    """Turn user errors into ``prog: error: <one line>`` and an exit status (2; 3 for divergence)."""
    from darenerf_plugin.engine.distributed import RankLost, is_main_process
    from darenerf_plugin.engine.trainer import Interrupted
    from darenerf_plugin.errors import TrainingDiverged

    warnings.formatwarning = _format_warning
    # under torchrun every rank raises the same error: rank 0 prints it (a lost rank is reported by whoever saw it)
    say = is_main_process()
    try:
        yield
    except UserError as exc:
        if say and not getattr(exc, "quiet", False):
            print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except (TrainingDiverged, RankLost) as exc:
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


def pop_option(argv: list[str], name: str) -> tuple[str | None, list[str]]:
    """Value of ``--name VALUE`` / ``--name=VALUE`` in argv (the option stays in argv for tyro)."""
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            return argv[i + 1], argv
        if a.startswith(name + "="):
            return a.split("=", 1)[1], argv
    return None, argv


def detect_dataparser(data: Path, name: str | None) -> tuple[str, registry.DataParserSpecification]:
    """The dataparser for a folder: the named one, or the first (by priority) whose detector accepts the folder."""
    parsers = registry.dataparsers()
    if name and name != "auto":
        if name not in parsers:
            raise ConfigError(f"unknown dataparser {name!r}; registered: {', '.join(sorted(parsers)) or 'none'}")
        return name, parsers[name]
    if not data.exists():
        raise ConfigError(f"{data}: dataset folder does not exist")
    if not data.is_dir():
        raise ConfigError(f"{data}: not a folder")
    for pname, spec in sorted(parsers.items(), key=lambda kv: -kv[1].priority):
        try:
            if spec.detect(data):
                return pname, spec
        except Exception as exc:  # a plugin's detector must not break detection for the others
            warnings.warn(f"dataparser {pname!r} detector failed on {data}: {exc}", registry.PluginWarning)
    raise ConfigError(f"{data}: no registered dataparser recognises this folder "
                      f"(registered: {', '.join(sorted(parsers))}); name one with --format")


def run_dir_arg(path: str | Path) -> Path:
    run = Path(path)
    if not (run / "config.json").is_file():
        raise ConfigError(f"{run}: not a run folder (no config.json)")
    return run
