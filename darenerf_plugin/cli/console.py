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
import os
import signal
import sys

from darenerf_plugin.errors import Terminated

# While the command's modules import (torch among them) nothing has been written, and an exception raised by a
# signal handler inside one of torch's C++ -> Python callbacks cannot unwind through C++ (the process aborts). So
# during the imports a signal ends the process at once with its line and status; afterwards it raises, and the
# command's own cleanup (the trainer's checkpoint, atomic writes) runs.
_IMPORT_PHASE = {"active": False, "prog": ""}


def _exit_now(signum: int) -> None:
    word, code = ("interrupted", 130) if signum == signal.SIGINT else ("terminated", 143)
    try:
        sys.stderr.write(f"{_IMPORT_PHASE['prog']}: {word}\n")
        sys.stderr.flush()
    finally:
        os._exit(code)


def _terminate(signum, frame):  # noqa: ANN001
    if _IMPORT_PHASE["active"]:
        _exit_now(signum)
    raise Terminated()


def _interrupt_while_importing(signum, frame):  # noqa: ANN001
    _exit_now(signum)


def _done() -> None:
    """The command's work is complete and written: a signal arriving during interpreter shutdown (seconds with
    torch loaded, after Python has reset its handlers) must not turn the finished command into a death by signal."""
    try:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:
        pass


def _import(module: str, prog: str):  # noqa: ANN202
    """Import torch and the command's module with signals ending the process at once (see _IMPORT_PHASE)."""
    _IMPORT_PHASE.update(active=True, prog=prog)
    sigint = None
    try:
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # an inherited "ignore" stays as it is
            sigint = signal.signal(signal.SIGINT, _interrupt_while_importing)
    except ValueError:
        pass
    try:
        import torch  # noqa: F401  (the slow import every command makes)

        return importlib.import_module(module)
    finally:
        _IMPORT_PHASE["active"] = False
        if sigint is not None:
            signal.signal(signal.SIGINT, sigint)


def _run(module: str, prog: str) -> None:
    try:
        signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread (an embedding application): leave its signals alone
        pass
    try:
        _import(module, prog).entrypoint()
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
