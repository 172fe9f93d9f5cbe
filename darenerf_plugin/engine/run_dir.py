"""The run folder: created once, never silently reused by a different run.

Layout::

    <run>/config.json        full TrainConfig (plain JSON, loads without pickle)
    <run>/components.json    what was built and why
    <run>/metrics.jsonl      one line per logged step
    <run>/events.log         schedule events, checkpoints, skipped steps
    <run>/checkpoints/step-<9 digits>.pt   the newest K checkpoints
    <run>/tensorboard/       TensorBoard scalars
    <run>/eval.json          darenerf-eval output (default path)
    <run>/renders/           darenerf-render output (default path)
"""

from __future__ import annotations

import datetime
import json
from pathlib import Path

from darenerf_plugin.configs import serialize
from darenerf_plugin.engine.checkpoint import list_checkpoints
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import UserError

CONFIG_FILE = "config.json"
# fields that may differ between the original command and its --resume
_RESUME_FREE = {"resume", "output_dir", "threads", "device", "log_every", "eval_every", "eval_images", "max_steps",
                "checkpoint_every", "keep_checkpoints", "eval_chunk", "train_chunk", "viewer", "viewer_port",
                "viewer_host", "preset_why"}


def default_run_dir(config: TrainConfig) -> Path:
    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H%M%S")
    return Path("outputs") / config.data.name / config.method_name / stamp


def _diff(a: object, b: object, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if not prefix and k in _RESUME_FREE:
                continue
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def prepare_run_dir(config: TrainConfig) -> Path:
    """Create (or, with --resume, re-open) the run folder and write config.json.

    Raises:
        UserError: the folder holds a run and --resume was not given, or --resume was given for a folder whose
            saved config differs from the requested one (the differing fields are named).
    """
    run = Path(config.output_dir) if config.output_dir is not None else default_run_dir(config)
    saved_path = run / CONFIG_FILE
    current = serialize.to_dict(config)
    if saved_path.exists():
        try:
            saved = json.loads(saved_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise UserError(f"{saved_path}: holds an unreadable config; refusing to reuse {run}") from None
        if not config.resume:
            raise UserError(f"{run} already holds a run ({saved.get('method_name', '?')}); pass --resume to "
                            f"continue it or choose another --output-dir")
        try:  # a config written by an older version lacks newer fields: they take their defaults, as on load
            saved = serialize.to_dict(serialize.from_dict(TrainConfig, saved))
        except (UserError, TypeError, ValueError, KeyError):
            pass  # compare the raw JSON: the differing fields get named below
        diff = _diff(saved, current)
        if diff:
            raise UserError(f"{run} holds a different run: --resume differs in {', '.join(diff[:6])}"
                            + (" ..." if len(diff) > 6 else ""))
        return run
    if list_checkpoints(run):
        raise UserError(f"{run} holds checkpoints of an unknown run (no {CONFIG_FILE}); choose another --output-dir")
    run.mkdir(parents=True, exist_ok=True)
    serialize.save_json(config, saved_path)
    return run


def load_run_config(run: Path) -> TrainConfig:
    """The TrainConfig saved in a run folder."""
    return serialize.load_json(TrainConfig, Path(run) / CONFIG_FILE)
