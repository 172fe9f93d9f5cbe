"""Optimiser construction and the learning-rate schedule (a pure function of the step)."""

from __future__ import annotations

import torch
from torch import nn

from darenerf_plugin.engine.train_config import OptimizerConfig


def build_optimizer(config: OptimizerConfig, groups: dict[str, list[nn.Parameter]]) -> torch.optim.Adam:
    """Adam over the model's parameter groups; unknown group names are an error naming the known ones."""
    lr = config.lr_grid
    lrs = {"grid": lr, "grid_lowpass": lr * config.lowpass_lr_scale, "grid_highpass": lr * config.highpass_lr_scale,
           "net": config.lr_net}
    groups = dict(groups)
    # A band at the grid's own rate joins the grid group, lowpass first, then highpass, then the rest: with both
    # scales 1 the parameter order (and so a checkpoint's optimiser state) is the planes' registration order, and a
    # run with only the lowpass scaled keeps the groups it had before the highpass could be scaled.
    if config.highpass_lr_scale == 1.0:
        groups["grid"] = list(groups.pop("grid_highpass", [])) + list(groups.get("grid", []))
    if config.lowpass_lr_scale == 1.0:
        groups["grid"] = list(groups.pop("grid_lowpass", [])) + list(groups.get("grid", []))
    unknown = set(groups) - set(lrs)
    if unknown:
        raise ValueError(f"model returned parameter groups {sorted(unknown)}; known groups: {sorted(lrs)}")
    param_groups = [{"params": ps, "lr": lrs[name], "name": name, "lr0": lrs[name]}
                    for name, ps in groups.items() if ps]
    # fused Adam: one kernel over all parameters; on CPU about 5x faster than the per-tensor loop, which matters
    # with DaReNeRF's 4x (DaReNeRF-S: 8x) plane parameters. Same update rule, deterministic.
    try:
        return torch.optim.Adam(param_groups, betas=config.betas, eps=config.eps, fused=True)
    except (RuntimeError, ValueError, TypeError):  # a device or dtype the fused kernel does not support
        return torch.optim.Adam(param_groups, betas=config.betas, eps=config.eps)


def lr_scale(config: OptimizerConfig, step: int, max_steps: int, reset_step: int) -> float:
    """Decay factor lr / lr0 at ``step``: ratio ** ((step - start) / max_steps), start = the last upsampling step
    when ``reset_on_upsample`` (TensoRF) else 0 (HexPlane)."""
    start = reset_step if config.reset_on_upsample else 0
    return config.lr_decay_ratio ** (max(step - start, 0) / max(max_steps, 1))


def set_lr(optimizer: torch.optim.Optimizer, scale: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = group["lr0"] * scale
