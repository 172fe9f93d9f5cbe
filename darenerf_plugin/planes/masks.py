"""Straight-through binary masks on coefficients (DaReNeRF-S, following Masked Wavelet NeRF, paper eq. 5-6)."""

from __future__ import annotations

import torch
from torch import Tensor


def straight_through_mask(values: Tensor, logits: Tensor) -> Tensor:
    """Apply a hard binary mask whose gradient is that of the soft mask.

    Forward value: ``values * 1[logits >= 0]`` (sigmoid >= 0.5 <=> logit >= 0). Backward (straight through the
    sigmoid): d/d values = sigmoid(logits), d/d logits = values * sigmoid'(logits). Written as
    ``v*s + stopgrad(v*h - v*s)`` exactly as MWN and the DaReNeRF paper (sg(H(M) - sigmoid(M))).
    """
    soft = torch.sigmoid(logits)
    hard = (logits >= 0).to(values.dtype)
    return values * soft + (values * hard - values * soft).detach()


def mask_loss(logits: list[Tensor]) -> Tensor:
    """L_m = sum of the raw logits over all masks (a sum, not a mean; MWN and DaReNeRF eq. 6)."""
    return sum(m.sum() for m in logits)  # type: ignore[return-value]


def kept_count(logits: list[Tensor]) -> int:
    """Coefficients the hard masks keep (logit >= 0, i.e. sigmoid >= 0.5)."""
    return sum(int((m >= 0).sum()) for m in logits)


def kept_fraction(logits: list[Tensor]) -> float:
    """Fraction of coefficients the hard masks keep."""
    return kept_count(logits) / max(sum(m.numel() for m in logits), 1)
