"""Checkpoints: atomic writes, the last K kept, safe loading, and parameters whose shapes grew during training.

A checkpoint is ``{"format", "step", "model", "optimizer", "rng", "trainer"}`` written with ``torch.save`` to a
temporary file that is flushed, fsync'ed and renamed (so a kill at any moment leaves the previous checkpoint
intact), and loaded with ``torch.load(weights_only=True)`` (no pickle code execution). The model's parameters may
have grown by coarse-to-fine upsampling since it was built; :func:`load_model_state` resizes them to the stored
shapes before loading, instead of replaying the schedule.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch
from torch import nn

from darenerf_plugin.errors import ConfigError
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


def save_checkpoint(run: Path, step: int, payload: dict[str, Any], keep: int) -> Path:
    """Atomically write ``step-<step>.pt`` and delete all but the newest ``keep`` checkpoints."""
    from darenerf_plugin.utils.diskspace import require_free

    path = checkpoint_dir(run) / f"step-{step:09d}.pt"
    data = {"format": FORMAT, "step": step, **payload}
    # the new file is written beside the old ones before they are deleted: it needs its own room
    require_free(path, _tensor_bytes(data), f"checkpoint {path.name}",
                 "free space (the older checkpoints are kept intact) and continue with --resume")
    atomic_write(path, lambda fh: torch.save(data, fh))
    for old in list_checkpoints(run)[:-max(keep, 1)]:
        old.unlink(missing_ok=True)
    return path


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
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise ConfigError(f"{path}: cannot read checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ConfigError(f"{path}: not a darenerf checkpoint (format {FORMAT})")
    return data


def _owner(module: nn.Module, key: str) -> tuple[nn.Module, str]:
    *path, leaf = key.split(".")
    for p in path:
        module = getattr(module, p)
    return module, leaf


def load_model_state(model: nn.Module, state: dict[str, torch.Tensor]) -> None:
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
        raise ConfigError(f"checkpoint does not match the model: {str(exc).splitlines()[0]}") from None
