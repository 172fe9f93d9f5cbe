"""The console scripts' first code: SIGINT and SIGTERM end a command cleanly from its very first import on.

A console script imports its module (tyro, torch, ...: seconds) before any of its code runs, so a Ctrl-C or a
SIGTERM arriving then used to print a traceback (SIGINT) or kill the process without a word (SIGTERM). These entry
points install the SIGTERM handler and import the command only afterwards; either signal then ends the command
with one line and 130 (SIGINT) or 143 (SIGTERM), wherever it arrives (imports, data loading, evaluation,
rendering, export). Everything written goes through atomic writes, so what was saved stays intact; the trainer
turns both signals into a checkpoint before it exits.
"""

from __future__ import annotations

import importlib
import signal
import sys

from darenerf_plugin.errors import Terminated


def _terminate(signum, frame):  # noqa: ANN001
    raise Terminated()


def _done() -> None:
    """The command's work is complete and written: a signal arriving during interpreter shutdown (seconds with
    torch loaded, after Python has reset its handlers) must not turn the finished command into a death by signal."""
    try:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:
        pass


def _run(module: str, prog: str) -> None:
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread (an embedding application): leave its signals alone
        pass
    try:
        importlib.import_module(module).entrypoint()
        _done()
    except SystemExit:
        _done()
        raise
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except Terminated:
        print(f"{prog}: terminated", file=sys.stderr)
        raise SystemExit(143) from None


def train() -> None:
    _run("darenerf_plugin.cli.train", "darenerf-train")


def evaluate() -> None:
    _run("darenerf_plugin.cli.evaluate", "darenerf-eval")


def render() -> None:
    _run("darenerf_plugin.cli.render", "darenerf-render")


def listing() -> None:
    _run("darenerf_plugin.cli.listing", "darenerf-list")


def export() -> None:
    _run("darenerf_plugin.cli.export", "darenerf-export")


def report() -> None:
    _run("darenerf_plugin.cli.report", "darenerf-report")


def view() -> None:
    _run("darenerf_plugin.cli.view", "darenerf-view")


def process() -> None:
    _run("darenerf_plugin.cli.process", "darenerf-process")
