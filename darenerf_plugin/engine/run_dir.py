"""The run folder: created once, never silently reused by a different run.

Layout::

    <run>/config.json        full TrainConfig (plain JSON, loads without pickle)
    <run>/train.lock         held (flock) by the trainer writing the run; names its PID
    <run>/components.json    what was built and why
    <run>/metrics.jsonl      one line per logged step
    <run>/events.log         schedule events, checkpoints, skipped steps
    <run>/checkpoints/step-<9 digits>.pt   the newest K checkpoints
    <run>/tensorboard/       TensorBoard scalars
    <run>/eval.json          darenerf-eval output (default path)
    <run>/renders/           darenerf-render output (default path)
"""

from __future__ import annotations

import contextlib
import datetime
import json
import shutil
from pathlib import Path

from darenerf_plugin.configs import serialize
from darenerf_plugin.engine.checkpoint import IDENTITY, IDENTITY_FREE, differences, list_checkpoints
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import FileError, UserError
from darenerf_plugin.utils.locks import FileLock, LockHeld

CONFIG_FILE = "config.json"
LOCK_FILE = "train.lock"
# fields that may differ between the original command and its --resume
RESUME_FREE = {"resume", "output_dir", "threads", "cpu_heap", "device", "log_every", "eval_every", "eval_images",
               "max_steps", "checkpoint_every", "keep_checkpoints", "keep_optimizer_states", "eval_chunk", "train_chunk",
               "viewer", "viewer_port", "viewer_host", "preset_why",
               *IDENTITY_FREE}


def default_run_dir(config: TrainConfig) -> Path:
    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H%M%S")
    return Path("outputs") / config.data.name / config.method_name / stamp


def prepare_run_dir(config: TrainConfig) -> tuple[Path, FileLock]:
    """Create (or, with --resume, re-open) the run folder, lock it for this trainer and write config.json.

    The lock (``<run>/train.lock``, an ``flock`` that the kernel drops when its holder dies, SIGKILL included)
    makes a second trainer on the same folder fail at start instead of writing interleaved checkpoints and
    metrics. Every refusal happens before anything is written.

    Returns:
        The run folder and its held lock (release it when training ends).

    Raises:
        UserError: the folder holds a run and --resume was not given, or --resume was given for a folder whose
            saved config differs from the requested one (the differing fields are named), or another trainer
            holds the folder.
        FileError: the folder cannot be created or written (a file in the way, read-only, disk full).
    """
    run = Path(config.output_dir) if config.output_dir is not None else default_run_dir(config)
    try:
        return _open(run, config)
    except OSError as exc:
        raise FileError(exc.filename or run, None, f"cannot use it as the run folder "
                                                   f"({exc.strerror or type(exc).__name__})") from None


def _check_saved(run: Path, config: TrainConfig) -> None:
    saved_path = run / CONFIG_FILE
    try:
        saved = json.loads(saved_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        saved = None
    if not isinstance(saved, dict):
        raise UserError(f"{saved_path}: holds an unreadable config; refusing to reuse {run}")
    if not config.resume:
        raise UserError(f"{run} already holds a run ({saved.get('method_name', '?')}); pass --resume to "
                        f"continue it or choose another --output-dir")
    try:  # a config written by an older version lacks newer fields: they take their defaults, as on load
        saved = serialize.to_dict(serialize.from_dict(TrainConfig, saved))
    except (UserError, TypeError, ValueError, KeyError):
        pass  # compare the raw JSON: the differing fields get named below
    diff = differences(saved, serialize.to_dict(config), RESUME_FREE)
    if diff:
        raise UserError(f"{run} holds a different run: --resume differs in {', '.join(diff[:6])}"
                        + (" ..." if len(diff) > 6 else ""))


def _lock(run: Path) -> FileLock:
    lock = FileLock(run / LOCK_FILE)
    try:
        lock.try_acquire()
    except LockHeld as held:
        raise UserError(f"{run} is in use by another trainer ({held.holder or 'holder unknown'}); wait for it to "
                        f"end or stop it first") from None
    return lock


def _open(run: Path, config: TrainConfig) -> tuple[Path, FileLock]:
    if run.exists() and not run.is_dir():
        raise FileError(run, None, "is a file, not a folder; choose another --output-dir")
    if (run / CONFIG_FILE).exists():
        _check_saved(run, config)
        return run, _lock(run)
    if list_checkpoints(run):
        raise UserError(f"{run} holds checkpoints of an unknown run (no {CONFIG_FILE}); choose another --output-dir")
    run.mkdir(parents=True, exist_ok=True)
    lock = _lock(run)
    try:
        if (run / CONFIG_FILE).exists():  # another trainer created this run since we looked
            _check_saved(run, config)
        else:
            serialize.save_json(config, run / CONFIG_FILE)
    except BaseException:
        lock.release()
        raise
    return run, lock


START_FILES = (CONFIG_FILE, "components.json", "metrics.jsonl", "events.log")
"""What a start writes before its first step (with ``tensorboard/`` and the lock)."""


def discard_failed_start(run: Path, lock: FileLock | None) -> None:
    """Remove what a fresh start wrote when it fails before its first step (a flag that breaks the first step, an
    out-of-memory): otherwise the folder holds a "run" with nothing in it that refuses the corrected command
    ("already holds a run"). Called by the trainer of a fresh start only (no --resume: its config.json is its
    own), with no checkpoint written; files it did not write stay, and so does a folder that is not empty then."""
    if list_checkpoints(run):  # e.g. a signal before the first step: its checkpoint is a result
        if lock is not None:
            lock.release()
        return
    for name in START_FILES:  # while the lock is held: no other trainer can have taken the folder meanwhile
        (run / name).unlink(missing_ok=True)
    shutil.rmtree(run / "tensorboard", ignore_errors=True)
    if lock is not None:
        lock.release()
    (run / LOCK_FILE).unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # not empty: someone else's files
        run.rmdir()


def load_run_config(run: Path) -> TrainConfig:
    """The TrainConfig saved in a run folder. A config written by an older version lacks newer fields, which take
    their defaults; one that lacks a whole part of what identifies the run (its method, scene or model) was damaged
    or edited, and defaults there would describe another run: it is refused, naming the part."""
    path = Path(run) / CONFIG_FILE
    raw = serialize.read_json(path)
    cfg = serialize.from_dict(TrainConfig, raw, where=str(path))
    for key in IDENTITY:
        if key not in raw:
            raise FileError(path, key, "missing: the run's config is incomplete (damaged or edited by hand)")
    return cfg
