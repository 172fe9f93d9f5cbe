"""Straight-through binary masks on coefficients (DaReNeRF-S, following Masked Wavelet NeRF, paper eq. 5-6)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from darenerf_plugin.kernels import native


class _StraightThrough(torch.autograd.Function):
    """``values * 1[logits >= 0]`` forward; backward the soft mask's gradients (see straight_through_mask)."""

    @staticmethod
    def forward(ctx: Any, values: Tensor, logits: Tensor) -> Tensor:
        ctx.save_for_backward(values, logits)
        if _native(values, logits):
            return native.load().straight_through_forward(values.contiguous(), logits.contiguous())
        return torch.where(logits >= 0, values, values.new_zeros(()))

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor | None, Tensor | None]:
        values, logits = ctx.saved_tensors
        want_v, want_l = bool(ctx.needs_input_grad[0]), bool(ctx.needs_input_grad[1])
        soft = torch.sigmoid(logits)
        if _native(values, logits):  # both products in one pass (kernels/mask_cpu.cpp), the same arithmetic;
            # a gradient not asked for comes back as None
            d_v, d_l = native.load().straight_through_backward(grad.contiguous(), values.contiguous(),
                                                               soft.contiguous(), want_v, want_l)
            return d_v, d_l
        d_values = grad * soft if want_v else None
        # the op autograd uses for sigmoid: grad * soft * (1 - soft) in one pass, so both gradients are the
        # reference formula's to the bit
        d_logits = torch.ops.aten.sigmoid_backward(grad * values, soft) if want_l else None
        return d_values, d_logits


def _native(values: Tensor, logits: Tensor) -> bool:
    """Whether the compiled CPU kernel takes the mask (CPU float32 / float64 tensors alike, the kernel built)."""
    return (values.device.type == "cpu" and logits.device.type == "cpu" and values.dtype == logits.dtype
            and values.dtype in (torch.float32, torch.float64) and values.shape == logits.shape
            and native.available())


def straight_through_mask(values: Tensor, logits: Tensor) -> Tensor:
    """Apply a hard binary mask whose gradient is that of the soft mask.

    Forward value: ``values * 1[logits >= 0]`` (sigmoid >= 0.5 <=> logit >= 0). Backward (straight through the
    sigmoid): d/d values = sigmoid(logits), d/d logits = values * sigmoid'(logits). MWN and the DaReNeRF paper
    write it ``v*s + stopgrad(v*h - v*s)`` (sg(H(M) - sigmoid(M))); :func:`straight_through_mask_reference` is
    that expression, which autograd runs in seven passes over every coefficient and four temporaries of their size
    forward. This is one pass forward (nothing kept but the inputs) and, after one sigmoid, one pass backward for
    both gradients, on CPU in ``kernels/mask_cpu.cpp`` (elsewhere the same arithmetic in PyTorch ops, two forward
    and three backward): at the quick LLFF preset's final grid a DaReNeRF-S step on the shelf is 1.30x faster
    (201 -> 155 ms; 167 ms with the PyTorch ops; ``benchmarks/bench_mask_step.py``, BENCHMARKS.md "DaReNeRF-S's
    straight-through mask in one pass"). The values are the reference's (for a kept coefficient, s >= 1/2, so v - v*s is exact and
    v*s + (v - v*s) = v; a pruned one gives 0), the gradients the same ops.
    """
    return _StraightThrough.apply(values, logits)


def straight_through_mask_reference(values: Tensor, logits: Tensor) -> Tensor:
    """:func:`straight_through_mask` written as MWN writes it (the twin the tests compare it with)."""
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
