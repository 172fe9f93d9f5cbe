"""Model sizes in bytes (the one definition every report, evaluation and export uses)."""

from __future__ import annotations

from torch import nn


def parameter_bytes(module: nn.Module) -> int:
    """Bytes of every parameter at its stored precision, training-only ones included (what a checkpoint's model
    holds); buffers (occupancy grids, resolutions) are not counted."""
    return sum(p.numel() * p.element_size() for p in module.parameters())


def dense_model_bytes(module: nn.Module) -> int:
    """The dense size (``results.model_bytes_dense``, the reference of every compression ratio): the bytes of the
    parameters the finished model holds, at their stored precision. Parameters that only training needs
    (``training_only_parameters()`` of a plane parameterisation: DaReNeRF-S's mask logits, one per coefficient)
    are left out, so DaReNeRF-S's dense size is DaReNeRF's, and a compressed DaReNeRF-S file is measured against
    the dense model it compresses, not against twice it."""
    skip = {id(p) for m in module.modules() if hasattr(m, "training_only_parameters")
            for p in m.training_only_parameters()}
    return sum(p.numel() * p.element_size() for p in module.parameters() if id(p) not in skip)
