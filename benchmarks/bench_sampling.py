"""Benchmark: plane-sampling backends -- native (compiled CPU kernel), embedding_bag, grid_sample -- forward and
forward+backward, with a check that they agree.

The case is the field's: K planes (1, C, H_k, W_k) sampled at the same P points, plane k reading two columns of
the (P, 4) normalised (x, y, z, t) points (XY, XZ, YZ, then (t, z), (t, y), (t, x) as HexPlane's partners).
Default: a D-NeRF field at the paper's scale -- C = 48, three 200x200 and three 150x200 planes, 4096 rays x 64 samples =
262144 points. ``grid_sample`` is :func:`sample_plane_reference` per plane (what HexPlane / TensoRF call);
``native`` and ``embedding_bag`` are :func:`sample_planes_at` with that backend (all K planes in one call).

Agreement: each backend's output and its gradient with respect to the planes (under one random cotangent) are
compared with grid_sample's; the script fails (exit 1) when they differ by more than --tolerance.

Timings are medians of --repeats runs after --warmup, round robin over backends so load from other processes
hits them alike.

Usage::

    python benchmarks/bench_sampling.py --threads 2 --repeats 7 --json bench_sampling.json
    python benchmarks/bench_sampling.py --points 4096 --shapes 32x32 32x32 --channels 8 --repeats 2   # smoke
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

import torch

import benchlib

AXES = [(0, 1), (0, 2), (1, 2), (3, 2), (3, 1), (3, 0)]


def parse_shape(text: str) -> tuple[int, int]:
    h, w = text.lower().split("x")
    return int(h), int(w)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    benchlib.add_common_args(ap, repeats=5)
    ap.add_argument("--channels", type=int, default=48)
    ap.add_argument("--shapes", nargs="+", default=["200x200"] * 3 + ["150x200"] * 3,
                    help="plane sizes HxW (at most 6: one per axis pair)")
    ap.add_argument("--points", type=int, default=4096 * 64, help="sample points (rays x samples)")
    ap.add_argument("--backends", nargs="+", default=["native", "embedding_bag", "grid_sample"],
                    choices=["native", "embedding_bag", "grid_sample"])
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="max |difference| allowed vs grid_sample")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    device = benchlib.setup(args)

    from darenerf_plugin.kernels import native
    from darenerf_plugin.kernels.plane_sampling import sample_plane_reference, sample_planes_at

    shapes = [parse_shape(s) for s in args.shapes]
    if not 1 <= len(shapes) <= len(AXES):
        raise SystemExit(f"--shapes: give 1 to {len(AXES)} plane sizes")
    dtype = getattr(torch, args.dtype)
    g = torch.Generator().manual_seed(args.seed)
    planes = [torch.randn(1, args.channels, h, w, generator=g, dtype=dtype).to(device).requires_grad_()
              for h, w in shapes]
    points = (torch.rand(args.points, 4, generator=g, dtype=dtype) * 2 - 1).to(device)
    axes = AXES[:len(planes)]
    cot = torch.randn(len(planes), args.points, args.channels, generator=g, dtype=dtype).to(device)

    backends = list(args.backends)
    notes = {}
    if "native" in backends and (device.type != "cpu" or not native.available()):
        backends.remove("native")
        notes["native"] = "skipped: " + ("CPU kernel only" if device.type != "cpu" else "kernel did not build")

    def forward(name: str) -> torch.Tensor:
        if name == "grid_sample":
            return torch.stack([sample_plane_reference(p, points[:, list(a)]) for p, a in zip(planes, axes)])
        return sample_planes_at(planes, points, axes, backend=name)  # type: ignore[arg-type]

    def fwd_only(name: str) -> Callable[[], Any]:
        def run() -> None:
            with torch.no_grad():
                forward(name)
        return run

    def fwd_bwd(name: str) -> Callable[[], Any]:
        def run() -> None:
            for p in planes:
                p.grad = None
            (forward(name) * cot).sum().backward()
        return run

    # agreement with grid_sample
    ref_out, ref_grads = None, None
    agree: dict[str, Any] = {}
    results: dict[str, Any] = {}
    for name in ["grid_sample"] + [b for b in backends if b != "grid_sample"]:
        fwd_bwd(name)()
        out = forward(name).detach()
        grads = [p.grad.detach().clone() for p in planes]
        if ref_out is None:
            ref_out, ref_grads = out, grads
            agree[name] = {"max_abs_out": 0.0, "max_abs_grad": 0.0}
            continue
        d_out = float((out - ref_out).abs().max())
        d_grad = max(float((a - b).abs().max()) for a, b in zip(grads, ref_grads))
        scale = max(float(g_.abs().max()) for g_ in ref_grads)
        agree[name] = {"max_abs_out": d_out, "max_abs_grad": d_grad, "max_abs_grad_relative": d_grad / scale}
    for name in backends:
        results[name] = {"forward": [], "forward_backward": []}
    for _ in range(args.warmup):
        for name in backends:
            fwd_only(name)()
            fwd_bwd(name)()
    for _ in range(args.repeats):
        for name in backends:
            results[name]["forward"].append(benchlib.timed(fwd_only(name), device))
            results[name]["forward_backward"].append(benchlib.timed(fwd_bwd(name), device))
    summary = {n: {k: benchlib.stats(v) for k, v in r.items()} for n, r in results.items()}

    print(f"# bench_sampling: {len(planes)} planes {args.shapes} x C={args.channels}, {args.points} points, "
          f"{args.dtype}, {device}, {args.threads} threads, {benchlib.cpu_model()}; median of {args.repeats}")
    ref = summary.get("grid_sample")
    rows = []
    for name in backends:
        s = summary[name]
        speedup = (ref["forward_backward"]["median"] / s["forward_backward"]["median"]) if ref else None
        a = agree.get(name, {})
        rows.append([name, 1e3 * s["forward"]["median"], 1e3 * s["forward_backward"]["median"],
                     1e3 * s["forward_backward"]["min"], speedup, a.get("max_abs_out"), a.get("max_abs_grad")])
    print(benchlib.markdown_table(["backend", "fwd ms", "fwd+bwd ms", "fwd+bwd ms (min)",
                                   "fwd+bwd speed-up vs grid_sample", "max |out - grid_sample|",
                                   "max |grad - grid_sample|"], rows))
    for n, why in notes.items():
        print(f"- {n}: {why}")
    ok = all(v["max_abs_out"] <= args.tolerance and v["max_abs_grad"] <= args.tolerance for v in agree.values())
    print(f"\nagreement within {args.tolerance:g}: {'yes' if ok else 'NO'}")
    benchlib.write_json(args.json, {"machine": benchlib.machine_info(device, args.threads), "args": vars(args)
                                    | {"json": str(args.json)}, "timings": summary, "agreement": agree,
                                    "agree_within_tolerance": ok, "notes": notes})
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
