"""Plane parameterisation in isolation: fit one 2-D feature plane to an image with Adam, dense texels against
DTCWT coefficients (the project's own DensePlanes / DarePlanes), at equal steps and each with its own best
learning rate from the same sweep.

What a NeRF adds on top (rays, fusion, the MLP) is left out, so what this measures is only what the
parameterisation changes in the optimisation: Adam normalises each coefficient's step, and a level-1 DTCWT
coefficient moves the decoded plane through the synthesis filters (the lowpass through the 7-tap g0o smoothing,
the 12 subbands at half resolution), so "lr 0.02" on coefficients is not "lr 0.02" on texels.

Two regimes, both seen through bilinear samples at random points, as rays see planes:
* ``dense``: every step draws points anywhere in the image (a well-observed plane);
* ``sparse``: the points are drawn from a fixed random subset of ``--observed`` of the pixel positions and the
  PSNR is measured on all of them (an under-observed plane, as a dynamic scene with one camera per time step
  leaves its space-time planes): here a parameterisation's implicit smoothing decides how well it fills the gaps.

    python benchmarks/ablate_plane_fit.py --image ../shared/data/dnerf/pinwheel/test/r_000.png --plane 64 \
        --steps 1500 --lrs 0.005 0.01 0.02 0.04 0.08 --seeds 0 1 --json ablate_plane_fit.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402

from darenerf_plugin.kernels.regularizers import total_variation  # noqa: E402
from darenerf_plugin.planes.dare import DarePlaneConfig  # noqa: E402
from darenerf_plugin.planes.dense import DensePlaneConfig  # noqa: E402


def load_target(path: Path | None, size: int) -> torch.Tensor:
    """(1, 3, size, size) target in [0, 1]: an image (alpha composited on white) or a synthetic oriented texture."""
    if path is None:
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
        ang = torch.atan2(yy, xx)
        img = torch.stack([0.5 + 0.5 * torch.sin(12 * ang), 0.5 + 0.5 * torch.cos(9 * (xx + yy)),
                           (xx * yy > 0).float()])
        return img[None]
    a = iio.imread(path).astype(np.float32) / 255.0
    if a.ndim == 2:
        a = a[..., None].repeat(3, -1)
    if a.shape[-1] == 4:
        a = a[..., :3] * a[..., 3:] + (1 - a[..., 3:])
    t = torch.from_numpy(np.ascontiguousarray(a[..., :3])).permute(2, 0, 1)[None]
    return F.interpolate(t, size=(size, size), mode="bilinear", align_corners=True, antialias=True)


def sample(img: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Bilinear samples (N, C) of a (1, C, H, W) image at points (N, 2) in [-1, 1] (align_corners=True)."""
    return F.grid_sample(img, pts[None, :, None, :], mode="bilinear", align_corners=True)[0, :, :, 0].T


def fit(kind: str, target: torch.Tensor, plane: int, lr: float, steps: int, batch: int, seed: int,
        observed: torch.Tensor | None, evals: list[int], lr_low: float | None, tv: float = 0.0) -> dict[str, float]:
    g = torch.Generator().manual_seed(seed)
    init = 0.1 * torch.randn(1, target.shape[1], plane, plane, generator=g)
    cfg = DensePlaneConfig() if kind == "dense" else DarePlaneConfig()
    planes = cfg.setup(init_planes=[init])
    if kind == "dare" and lr_low is not None:
        groups = [{"params": list(planes.lowpass.parameters()), "lr": lr_low, "lr0": lr_low},
                  {"params": list(planes.highpass.parameters()), "lr": lr, "lr0": lr}]
    else:
        groups = [{"params": list(planes.parameters()), "lr": lr, "lr0": lr}]
    opt = torch.optim.Adam(groups, betas=(0.9, 0.99), eps=1e-8)
    H = target.shape[-1]
    grid = torch.stack(torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, H), indexing="xy"), -1)
    grid = grid.reshape(-1, 2)
    out: dict[str, float] = {}
    for step in range(1, steps + 1):
        for gr in opt.param_groups:
            gr["lr"] = gr["lr0"] * 0.1 ** (step / steps)
        if observed is None:
            pts = torch.rand(batch, 2, generator=g) * 2 - 1
        else:
            pts = observed[torch.randint(len(observed), (batch,), generator=g)]
        plane_now = planes.decode()[0]
        loss = F.mse_loss(sample(plane_now, pts), sample(target, pts))
        if tv > 0:  # HexPlane's TV on the decoded plane, decayed with the learning rate as HexPlane does
            loss = loss + tv * 0.1 ** (step / steps) * total_variation(plane_now)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step in evals:
            with torch.no_grad():
                mse = F.mse_loss(sample(planes.decode()[0], grid), sample(target, grid)).item()
            out[str(step)] = -10 * math.log10(max(mse, 1e-12))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--image", type=Path, default=None, help="target image (default: a synthetic oriented texture)")
    ap.add_argument("--size", type=int, default=128, help="target resolution (pixels per side)")
    ap.add_argument("--plane", type=int, default=64, help="plane resolution (texels per side; even)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=2048, help="sample points per step")
    ap.add_argument("--lrs", type=float, nargs="+", default=[0.005, 0.01, 0.02, 0.04, 0.08])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--observed", type=float, default=0.1, help="sparse regime: fraction of pixel positions seen")
    ap.add_argument("--regimes", nargs="+", default=["dense", "sparse"], choices=["dense", "sparse"])
    ap.add_argument("--tv", type=float, nargs="+", default=[0.0], help="TV weights on the decoded plane")
    ap.add_argument("--lowpass-lr-ratio", type=float, nargs="*", default=[],
                    help="also run DaRe with the lowpass at lr x RATIO (highpass at lr)")
    benchlib.add_common_args(ap, repeats=1)
    args = ap.parse_args()
    device = benchlib.setup(args)
    target = load_target(args.image, args.size)
    evals = sorted({args.steps // 10, args.steps // 3, args.steps})
    results = []
    t0 = time.perf_counter()
    variants = [("dense", None), ("dare", None)] + [("dare", r) for r in args.lowpass_lr_ratio]
    for regime in args.regimes:
        observed = None
        if regime == "sparse":
            g = torch.Generator().manual_seed(1234)
            n = args.size * args.size
            idx = torch.randperm(n, generator=g)[: int(args.observed * n)]
            axis = torch.linspace(-1, 1, args.size)
            observed = torch.stack([axis[idx % args.size], axis[idx // args.size]], -1)
        for (kind, ratio), tv in [(v, tv) for v in variants for tv in args.tv]:
            for lr in args.lrs:
                for seed in args.seeds:
                    r = fit(kind, target, args.plane, lr, args.steps, args.batch, seed, observed, evals,
                            None if ratio is None else lr * ratio, tv)
                    name = kind if ratio is None else f"dare (lowpass lr x{ratio:g})"
                    name += f" tv={tv:g}" if len(args.tv) > 1 or tv else ""
                    results.append({"regime": regime, "variant": name, "lr": lr, "seed": seed, "psnr": r})
                    print(f"{regime:6s} {name:24s} lr {lr:<7g} seed {seed}: "
                          + " ".join(f"@{k} {v:.2f}" for k, v in r.items()), flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s\n")
    # table: mean over seeds per (regime, variant, lr), and each variant's best lr at the final step
    last = str(evals[-1])
    print("| regime | variant | lr | " + " | ".join(f"PSNR @{k}" for k in evals) + " |")
    print("|---|---|---:|" + "---:|" * len(evals))
    best: dict[tuple[str, str], tuple[float, float]] = {}
    for regime in args.regimes:
        for name in dict.fromkeys(r["variant"] for r in results):
            for lr in args.lrs:
                rs = [r for r in results if (r["regime"], r["variant"], r["lr"]) == (regime, name, lr)]
                means = {k: float(np.mean([r["psnr"][str(k)] for r in rs])) for k in evals}
                print(f"| {regime} | {name} | {lr:g} | " + " | ".join(f"{means[k]:.2f}" for k in evals) + " |")
                if means[int(last)] > best.get((regime, name), (-1.0, 0.0))[0]:
                    best[(regime, name)] = (means[int(last)], lr)
    print("\nbest learning rate per variant (same sweep for each):")
    for (regime, name), (v, lr) in best.items():
        print(f"  {regime:6s} {name:24s} lr {lr:g}: {v:.2f} dB")
    if args.json:
        args.json.write_text(json.dumps({"machine": benchlib.machine_info(device, args.threads),
                                         "args": {k: str(v) for k, v in vars(args).items()},
                                         "results": results}, indent=1))


if __name__ == "__main__":
    main()
