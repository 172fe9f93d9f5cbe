"""Model sizes in bytes (the one definition every report, evaluation and export uses)."""

from __future__ import annotations

from torch import nn


def parameter_bytes(module: nn.Module) -> int:
    """Bytes of every parameter at its stored precision: the dense size (``results.model_bytes_dense``); buffers
    (occupancy grids, resolutions) are not counted."""
    return sum(p.numel() * p.element_size() for p in module.parameters())
