"""Diagnostic: how far Adam's steps move a run's decoded planes, band by band.

Reads a checkpoint's optimiser state (Adam's moments m, v at the last step) and forms the step Adam takes with
them, lr * m_hat / (sqrt(v_hat) + eps), for every plane parameter. For DTCWT planes the step of the lowpass and the
step of the oriented subbands are decoded separately through the (linear) inverse DTCWT, so the table shows how
much of the change of the decoded planes each band makes; for dense planes the texel step is the change itself.
Two Adam statistics per band go with it: the share of coefficients whose gradient is above Adam's eps (below it
Adam is plain SGD with rate lr / eps), and there the mean of |m_hat| / (sqrt(v_hat) + eps), the step as a fraction
of the rate (near 1: the gradient keeps its sign from batch to batch; near 0.2 and below: the step is mostly noise).
BENCHMARKS.md, "Where DaReNeRF's fitting deficit comes from".

Usage::

    python benchmarks/diag_adam_steps.py --run OUT/darenerf-run OUT/hexplane-run [--checkpoint-step 1000]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch
from torch import Tensor

from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.engine.optim import build_optimizer
from darenerf_plugin.planes.dare import DarePlanes
from darenerf_plugin.planes.masks import straight_through_mask
from darenerf_plugin.wavelets import dtcwt_inverse


def adam_step(state: dict, group: dict) -> tuple[Tensor, Tensor]:
    """(step, sqrt(v_hat)) of a parameter from its Adam state and parameter group."""
    b1, b2 = group["betas"]
    t = float(state["step"])
    m_hat = state["exp_avg"] / (1 - b1**t)
    root_v = (state["exp_avg_sq"] / (1 - b2**t)).sqrt()
    return group["lr"] * m_hat / (root_v + group["eps"]), root_v


class Band:
    """Sums over the tensors of one band: decoded-plane step energy, and Adam's statistics."""

    def __init__(self) -> None:
        self.decoded_sq = 0.0
        self.decoded_n = 0
        self.coeffs = 0
        self.active = 0
        self.fraction_sum = 0.0

    def add_coefficients(self, step: Tensor, root_v: Tensor, lr: float, eps: float) -> None:
        active = root_v > eps
        self.coeffs += step.numel()
        self.active += int(active.sum())
        self.fraction_sum += float((step.abs() / lr)[active].sum()) if lr > 0 else 0.0

    def add_decoded(self, change: Tensor) -> None:
        self.decoded_sq += float(change.double().pow(2).sum())
        self.decoded_n += change.numel()

    def row(self) -> dict[str, float]:
        return {"decoded_step_rms": math.sqrt(self.decoded_sq / max(self.decoded_n, 1)),
                "active_share": self.active / max(self.coeffs, 1),
                "step_fraction_where_active": self.fraction_sum / max(self.active, 1),
                "coefficients": self.coeffs}


def _masked(step: Tensor, logits: Tensor | None) -> Tensor:
    """The step as the decoded plane sees it: DaReNeRF-S's hard mask (forward value) applied."""
    return step if logits is None else straight_through_mask(step, logits)


def plane_steps(run: Path, checkpoint: Path | None = None) -> dict[str, object]:
    """The per-band table of one run (see the module docstring)."""
    loaded = load_run(run, device="cpu", checkpoint=checkpoint)
    data = ckpt.load_checkpoint(loaded.checkpoint)
    if not data.get("optimizer"):
        raise SystemExit(f"{loaded.checkpoint}: no optimiser state in this checkpoint (kept only in the newest ones; "
                         f"see --keep-optimizer-states)")
    model = loaded.pipeline.model
    optimizer = build_optimizer(loaded.config.optim, model.param_groups())
    optimizer.load_state_dict(data["optimizer"])
    planes = model.field.planes
    bands: dict[str, Band] = {}
    total = Band()

    group_of = {id(p): g for g in optimizer.param_groups for p in g["params"]}

    def account(name: str, p: Tensor) -> Tensor | None:
        state = optimizer.state.get(p)
        if not state:
            return None
        group = group_of[id(p)]
        step, root_v = adam_step(state, group)
        bands.setdefault(name, Band()).add_coefficients(step, root_v, group["lr"], group["eps"])
        return step

    with torch.no_grad():
        if isinstance(planes, DarePlanes):
            cfg = planes.config
            low_masks = list(planes.lowpass_mask) if planes.lowpass_mask is not None else [None] * len(planes.lowpass)
            high_masks = ([list(ms) for ms in planes.highpass_mask] if planes.highpass_mask is not None
                          else [[None] * len(hs) for hs in planes.highpass])
            for lo, hs, lm, hms in zip(planes.lowpass, planes.highpass, low_masks, high_masks):
                d_lo = account("lowpass", lo)
                d_hs = [account("subbands", h) for h in hs]
                d_lo = torch.zeros_like(lo) if d_lo is None else _masked(d_lo, lm)
                d_hs = [torch.zeros_like(h) if d is None else _masked(d, m) for h, d, m in zip(hs, d_hs, hms)]
                from_lo = dtcwt_inverse(d_lo, [torch.zeros_like(h) for h in hs], biort=cfg.biort, qshift=cfg.qshift)
                from_hs = dtcwt_inverse(torch.zeros_like(d_lo), d_hs, biort=cfg.biort, qshift=cfg.qshift)
                bands["lowpass"].add_decoded(from_lo)
                bands["subbands"].add_decoded(from_hs)
                total.add_decoded(from_lo + from_hs)
        else:
            for p in planes.parameters():
                d = account("texels", p)
                if d is not None:
                    bands["texels"].add_decoded(d)
                    total.add_decoded(d)
    return {"run": str(run), "step": loaded.step, "method": loaded.config.method_name,
            "bands": {k: b.row() for k, b in bands.items()},
            "decoded_step_rms_total": total.row()["decoded_step_rms"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, nargs="+", required=True)
    ap.add_argument("--checkpoint-step", type=int, default=None,
                    help="use the checkpoint of this step (default: the newest readable one)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    for run in args.run:
        path = None
        if args.checkpoint_step is not None:
            path = next((c for c in ckpt.list_checkpoints(run) if ckpt.checkpoint_step(c) == args.checkpoint_step), None)
            if path is None:
                raise SystemExit(f"{run}: no checkpoint of step {args.checkpoint_step}")
        rows.append(plane_steps(run, path))
    print("| run | method | step | band | decoded-plane step RMS | gradient above eps | step / lr there |")
    print("|---|---|---:|---|---:|---:|---:|")
    for r in rows:
        for band, b in r["bands"].items():
            print(f"| {Path(r['run']).name} | {r['method']} | {r['step']} | {band} | {b['decoded_step_rms']:.3g} | "
                  f"{100 * b['active_share']:.1f} % | {b['step_fraction_where_active']:.3f} |")
        print(f"| {Path(r['run']).name} | {r['method']} | {r['step']} | all | {r['decoded_step_rms_total']:.3g} | | |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
