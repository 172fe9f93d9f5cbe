"""Checkpoints: atomic writes, the last K kept, safe loading, and parameters whose shapes grew during training.

A checkpoint is ``{"format", "step", "model", "optimizer", "rng", "trainer"}`` written with ``torch.save`` to a
temporary file that is flushed, fsync'ed and renamed (so a kill at any moment leaves the previous checkpoint
intact), and loaded with ``torch.load(weights_only=True)`` (no pickle code execution). The optimiser state (Adam's
two moments: twice the model's size) is what ``--resume`` continues with, so only the newest ``keep_optimizer``
checkpoints keep it; an older one is rewritten (atomically) without it when it ages out, and holds
``"optimizer": None``: resuming from it (when every newer one is unreadable) restarts the moments, and says so.
The model's parameters may have grown by coarse-to-fine upsampling since it was built; :func:`load_model_state`
resizes them to the stored shapes before loading, instead of replaying the schedule.

Before any tensor is loaded a checkpoint is checked against the run that loads it (:func:`check_matches`): its
format version, the run config it was written under (method, field, plane type, dataset and every other field that
must stay the same across ``--resume``), and its parameter names, ranks and dtypes. Every failure is a
:class:`~darenerf_plugin.errors.CheckpointError` naming the checkpoint file and the key at fault. A checkpoint that
cannot be read is skipped by :func:`newest_readable` in favour of the next older one, and the caller says so.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import warnings
import zipfile
from pathlib import Path
from collections.abc import Iterable
from typing import Any

import torch
from torch import nn

from darenerf_plugin.errors import CheckpointError, ConfigError, RunWarning
from darenerf_plugin.utils.io import atomic_write

FORMAT = 1
_NAME = re.compile(r"^step-(\d{9})\.pt$")


def checkpoint_dir(run: Path) -> Path:
    return Path(run) / "checkpoints"


def list_checkpoints(run: Path) -> list[Path]:
    """Checkpoints of a run, oldest first (temporary files of an interrupted write are ignored)."""
    d = checkpoint_dir(run)
    if not d.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in d.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def checkpoint_step(path: Path) -> int | None:
    """The step in a checkpoint's file name."""
    m = _NAME.match(Path(path).name)
    return int(m.group(1)) if m else None


def latest_checkpoint(run: Path) -> Path | None:
    ckpts = list_checkpoints(run)
    return ckpts[-1] if ckpts else None


def save_checkpoint(run: Path, step: int, payload: dict[str, Any], keep: int, keep_optimizer: int | None = None) -> Path:
    """Atomically write ``step-<step>.pt``, delete all but the newest ``keep`` checkpoints, and drop the optimiser
    state from all but the newest ``keep_optimizer`` (None: from none)."""
    from darenerf_plugin.utils.diskspace import require_free

    path = checkpoint_dir(run) / f"step-{step:09d}.pt"
    data = {"format": FORMAT, "step": step, **payload}
    # the new file is written beside the old ones before they are deleted: it needs its own room
    require_free(path, _tensor_bytes(data), f"checkpoint {path.name}",
                 "free space (the older checkpoints are kept intact) and continue with --resume")
    atomic_write(path, lambda fh: torch.save(data, fh))
    kept = list_checkpoints(run)
    for old in kept[:-max(keep, 1)]:
        old.unlink(missing_ok=True)
    kept = kept[-max(keep, 1):]
    if keep_optimizer is not None and len(kept) > max(keep_optimizer, 1):
        # only the one that has just aged out: the older ones were rewritten when they aged out in turn (a read and
        # a rewrite per save, not one per kept checkpoint)
        drop_optimizer_state(kept[-max(keep_optimizer, 1) - 1])
    return path


def drop_optimizer_state(path: Path) -> bool:
    """Rewrite checkpoint ``path`` atomically with ``"optimizer": None`` (True when it held a state to drop). A
    checkpoint that cannot be read is left as it is (:func:`newest_readable` deals with it)."""
    from darenerf_plugin.utils.diskspace import require_free

    try:
        data = load_checkpoint(path)
    except CheckpointError:
        return False
    if data["optimizer"] is None:
        return False
    data["optimizer"] = None
    require_free(path, _tensor_bytes(data), f"checkpoint {path.name} without its optimiser state",
                 "free space and continue with --resume")
    atomic_write(path, lambda fh: torch.save(data, fh))
    return True


def _tensor_bytes(obj: Any) -> int:
    """Bytes of the tensors in a nested checkpoint payload (what torch.save writes, up to a small header)."""
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, dict):
        return sum(_tensor_bytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_tensor_bytes(v) for v in obj)
    return 0


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint (no pickle code runs) and check its structure.

    Raises:
        CheckpointError: unreadable, of another format version, or missing / mistyped keys (named).
    """
    try:
        is_zip = zipfile.is_zipfile(path)  # torch.save's format; anything else is damaged or foreign
    except OSError as exc:
        raise CheckpointError(path, None, f"cannot read checkpoint ({exc.strerror})") from None
    if not is_zip:
        raise CheckpointError(path, None, "cannot read checkpoint (damaged or not a torch.save file)")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError:  # weights_only refused a global: never retry without it (that runs code)
        raise CheckpointError(path, None, "cannot read checkpoint (it holds objects other than tensors and plain "
                                          "values; refused, as loading them could run code)") from None
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise CheckpointError(path, None, f"cannot read checkpoint ({type(exc).__name__}: {first[:200]})") from None
    if not isinstance(data, dict) or "format" not in data:
        raise CheckpointError(path, "format", "not a darenerf checkpoint")
    if data["format"] != FORMAT:
        raise CheckpointError(path, "format", f"checkpoint format {data['format']!r}; this version reads format "
                                              f"{FORMAT}")
    for key, kind in (("step", int), ("model", dict), ("optimizer", dict), ("rng", dict), ("trainer", dict)):
        if key not in data:
            raise CheckpointError(path, key, "missing")
        if key == "optimizer" and data[key] is None:  # an older checkpoint: the model only (see the module doc)
            continue
        if not isinstance(data[key], kind) or (kind is int and isinstance(data[key], bool)):
            raise CheckpointError(path, key, f"expected {kind.__name__}, got {type(data[key]).__name__}")
    if data["step"] < 0:
        raise CheckpointError(path, "step", f"must be >= 0, got {data['step']}")
    for key, value in data["model"].items():
        if not isinstance(value, torch.Tensor):
            raise CheckpointError(path, f"model.{key}", f"expected a tensor, got {type(value).__name__}")
    for key in ("torch", "data", "jitter"):
        if not isinstance(data["rng"].get(key), torch.Tensor):
            raise CheckpointError(path, f"rng.{key}", "missing or not a tensor")
    for key in ("train_seconds", "reset_step", "nonfinite_total"):
        value = data["trainer"].get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CheckpointError(path, f"trainer.{key}", "missing or not a number")
    if "config" in data and not isinstance(data["config"], str):
        raise CheckpointError(path, "config", "expected the run config as JSON text")
    return data


def newest_readable(run: Path, map_location: str | torch.device = "cpu",
                    set_aside: bool = False) -> tuple[Path, dict[str, Any]] | None:
    """The newest checkpoint of ``run`` that reads and is well formed, with its content (None: no checkpoint).

    An unreadable newer one is skipped with a :class:`RunWarning` naming it. With ``set_aside`` (``--resume``) it
    is also renamed to ``<name>.corrupt``: left in place, its higher step would stay the newest and new checkpoints
    would be pruned in its favour.

    Raises:
        CheckpointError: checkpoints exist but none is readable (the oldest one's problem is named, and that no
            other checkpoint is left; the newer ones were each warned of).
    """
    found = list_checkpoints(run)
    for k, path in enumerate(reversed(found)):
        try:
            data = load_checkpoint(path, map_location=map_location)
        except CheckpointError as exc:
            note = ""
            if set_aside:
                aside = path.with_name(path.name + ".corrupt")
                os.replace(path, aside)
                note = f"; moved aside to {aside.name}"
            older = len(found) - 1 - k
            if older:
                warnings.warn(f"{exc}{note}; falling back to the previous checkpoint", RunWarning)
                continue
            # the oldest one: nothing is left to fall back to, which the error says (the newer ones were warned of)
            left = (f"there is no other checkpoint in {checkpoint_dir(run)} to fall back to" if len(found) == 1 else
                    f"no readable checkpoint is left in {checkpoint_dir(run)} (none of its {len(found)} reads)")
            raise CheckpointError(exc.path, exc.field, f"{exc.problem}{note}; {left}") from None
        return path, data
    return None


def differences(saved: Any, current: Any, ignore: Iterable[str] = (), prefix: str = "") -> list[str]:
    """Dotted names of the fields where two serialised configs differ (the dotted names in ``ignore`` skipped, e.g.
    ``threads`` or ``model.render_early_stop``)."""
    ignore = set(ignore)
    if isinstance(saved, dict) and isinstance(current, dict):
        out = []
        for k in sorted(set(saved) | set(current)):
            if f"{prefix}{k}" in ignore:
                continue
            out += differences(saved.get(k), current.get(k), ignore, f"{prefix}{k}.")
        return out
    return [] if saved == current else [prefix.rstrip(".")]


def with_defaults(saved: dict[str, Any]) -> dict[str, Any]:
    """A recorded run config read back through :class:`TrainConfig` and serialised again: a field added to the
    configs after the checkpoint was written takes its default, as it does when the run's config.json is read
    (``load_run_config``), so it is not a difference. A record that does not read back (a field since removed) is
    compared as it is."""
    from darenerf_plugin.configs import serialize
    from darenerf_plugin.engine.train_config import TrainConfig  # the engine's config imports this module's users

    try:
        return serialize.to_dict(serialize.from_dict(TrainConfig, saved))
    except ConfigError:
        return saved


IDENTITY = ("method_name", "data", "dataparser", "model")
"""The config fields that make a checkpoint belong to a run: the method, the scene (folder and dataparser
settings) and the model (field, plane type, sizes, schedules). Schedules, logging and data sampling may change."""
IDENTITY_FREE = ("model.render_early_stop",)
"""Model fields that only evaluation and rendering read: no part of what a checkpoint holds."""


def check_matches(path: Path, data: dict[str, Any], config: dict[str, Any], model: nn.Module) -> None:
    """Refuse a checkpoint written by another run, before any of its tensors is loaded.

    Args:
        path: the checkpoint (for the message).
        data: its content (from :func:`load_checkpoint`).
        config: the loading run's serialised config (``serialize.to_dict``); its :data:`IDENTITY` fields must
            equal those recorded in the checkpoint.
        model: the model about to receive the state.

    Raises:
        CheckpointError: naming the checkpoint and the first differing config fields or parameters.
    """
    if "config" in data:
        try:
            saved = json.loads(data["config"])
        except json.JSONDecodeError:
            raise CheckpointError(path, "config", "the recorded run config is not valid JSON") from None
        if not isinstance(saved, dict):
            raise CheckpointError(path, "config", "the recorded run config is not a JSON object")
        saved = with_defaults(saved)
        diff = differences({k: saved.get(k) for k in IDENTITY}, {k: config.get(k) for k in IDENTITY}, IDENTITY_FREE)
        if diff:
            raise CheckpointError(path, "config", f"written by a different run: differs in {', '.join(diff[:6])}"
                                                  + (" ..." if len(diff) > 6 else ""))
    else:  # checkpoints from before the config was recorded name their method only
        method = data["trainer"].get("method")
        if method is not None and method != config.get("method_name"):
            raise CheckpointError(path, "trainer.method", f"written by {method}, not {config.get('method_name')}")
    own = model.state_dict()
    missing = sorted(set(own) - set(data["model"]))
    unexpected = sorted(set(data["model"]) - set(own))
    for what, keys in (("lacks", missing), ("has unknown", unexpected)):
        if keys:
            raise CheckpointError(path, "model", f"{what} parameter(s) {', '.join(keys[:4])}"
                                                 + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")
                                                 + " for this model")
    for key, value in data["model"].items():
        mine = own[key]
        if value.dim() != mine.dim() or value.dtype != mine.dtype:
            raise CheckpointError(path, f"model.{key}", f"{value.dtype} of shape {tuple(value.shape)} does not fit "
                                                        f"the model's {mine.dtype} of shape {tuple(mine.shape)}")


def _owner(module: nn.Module, key: str) -> tuple[nn.Module, str]:
    *path, leaf = key.split(".")
    for p in path:
        module = getattr(module, p)
    return module, leaf


def load_model_state(model: nn.Module, state: dict[str, torch.Tensor], source: Path | None = None) -> None:
    """Load a state dict whose tensors may differ in shape from the model's (grown planes, cropped grids).

    Every parameter and buffer with a different shape is replaced by an empty one of the stored shape first, then
    the state is loaded strictly (a missing or unexpected key is still an error).
    """
    own = model.state_dict()
    for key, value in state.items():
        if key in own and own[key].shape != value.shape:
            module, leaf = _owner(model, key)
            if leaf in module._parameters:
                old = module._parameters[leaf]
                module._parameters[leaf] = nn.Parameter(
                    torch.empty(value.shape, dtype=old.dtype, device=old.device), requires_grad=old.requires_grad)
            elif leaf in module._buffers:
                old = module._buffers[leaf]
                module._buffers[leaf] = torch.empty(value.shape, dtype=old.dtype, device=old.device)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(source or "checkpoint", "model",
                              f"does not match the model: {str(exc).splitlines()[0]}") from None
