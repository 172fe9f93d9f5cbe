"""Benchmark: our DTCWT (darenerf_plugin.wavelets) against pytorch_wavelets, side by side in one run.

Cases, on a (1, C, S, S) input (default C = 48, S = 200: one DaReNeRF plane stack) for near_sym_a/qshift_a and
near_sym_b/qshift_b:

* ``inverse J=1 fwd+bwd``: decode lowpass (1, C, S, S) + highpass (1, C, 6, S/2, S/2, 2), then backward of
  ``out.sum()`` into both (the per-step cost of a DaRe plane in training). This is the acceptance case.
* ``inverse J=1 fwd``: the decode alone, no autograd.
* ``forward J=1 fwd`` / ``forward J=1 fwd+bwd``: the analysis (used at initialisation and plane upsampling).
* ``forward J=3 fwd``: a 3-level analysis, for reference.

Each timing is the median of ``--repeats`` runs after ``--warmup`` runs. Repeats go round robin over all cases,
ours then pytorch_wavelets within each, so that load from other processes on a shared machine hits every case and
both implementations alike; the JSON also keeps every sample and the minimum.

Usage::

    python benchmarks/bench_dtcwt.py --repeats 21 --threads 2 --json bench.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
import warnings
from collections.abc import Callable

import torch

from darenerf_plugin.wavelets import dtcwt_forward, dtcwt_inverse

FILTERS = [("near_sym_a", "qshift_a"), ("near_sym_b", "qshift_b")]


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def timed(fn: Callable[[], None]) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def make_cases(channels: int, size: int, biort: str, qshift: str, ptw) -> list[tuple[str, Callable, Callable | None]]:
    g = torch.Generator().manual_seed(0)
    low = torch.randn(1, channels, size, size, generator=g, requires_grad=True)
    high = torch.randn(1, channels, 6, size // 2, size // 2, 2, generator=g, requires_grad=True)
    img = torch.randn(1, channels, size, size, generator=g, requires_grad=True)
    p_inv = ptw.DTCWTInverse(biort=biort, qshift=qshift) if ptw else None
    p_fwd1 = ptw.DTCWTForward(biort=biort, qshift=qshift, J=1) if ptw else None
    p_fwd3 = ptw.DTCWTForward(biort=biort, qshift=qshift, J=3) if ptw else None

    def clear() -> None:
        low.grad = high.grad = img.grad = None

    def ours_inv_bwd() -> None:
        clear()
        dtcwt_inverse(low, [high], biort, qshift).sum().backward()

    def ptw_inv_bwd() -> None:
        clear()
        p_inv((low, [high])).sum().backward()

    def ours_inv() -> None:
        with torch.no_grad():
            dtcwt_inverse(low, [high], biort, qshift)

    def ptw_inv() -> None:
        with torch.no_grad():
            p_inv((low, [high]))

    def ours_fwd() -> None:
        with torch.no_grad():
            dtcwt_forward(img, 1, biort, qshift)

    def ptw_fwd() -> None:
        with torch.no_grad():
            p_fwd1(img)

    def ours_fwd_bwd() -> None:
        clear()
        lo, hs = dtcwt_forward(img, 1, biort, qshift)
        (lo.sum() + hs[0].sum()).backward()

    def ptw_fwd_bwd() -> None:
        clear()
        lo, hs = p_fwd1(img)
        (lo.sum() + hs[0].sum()).backward()

    def ours_fwd3() -> None:
        with torch.no_grad():
            dtcwt_forward(img, 3, biort, qshift)

    def ptw_fwd3() -> None:
        with torch.no_grad():
            p_fwd3(img)

    if ptw:  # same numbers, or the comparison is meaningless
        with torch.no_grad():
            d_inv = (dtcwt_inverse(low, [high], biort, qshift) - p_inv((low, [high]))).abs().max().item()
            lo, hs = dtcwt_forward(img, 3, biort, qshift)
            plo, phs = p_fwd3(img)
            d_fwd = max((lo - plo).abs().max().item(), *((a - b).abs().max().item() for a, b in zip(hs, phs)))
        print(f"# {biort}/{qshift}: max |ours - pytorch_wavelets| inverse {d_inv:.2e}, forward J=3 {d_fwd:.2e}")

    return [
        ("inverse J=1 fwd+bwd", ours_inv_bwd, ptw_inv_bwd if ptw else None),
        ("inverse J=1 fwd", ours_inv, ptw_inv if ptw else None),
        ("forward J=1 fwd", ours_fwd, ptw_fwd if ptw else None),
        ("forward J=1 fwd+bwd", ours_fwd_bwd, ptw_fwd_bwd if ptw else None),
        ("forward J=3 fwd", ours_fwd3, ptw_fwd3 if ptw else None),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=21, help="timed runs per case (median reported)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed runs per case first")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    ap.add_argument("--channels", type=int, default=48)
    ap.add_argument("--size", type=int, default=200, help="plane height = width (even)")
    ap.add_argument("--json", type=str, default=None, help="write the results here")
    ap.add_argument("--only", type=str, default=None, help="time only the cases whose name contains this")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pytorch_wavelets imports pkg_resources
        try:
            import pytorch_wavelets as ptw
        except ImportError:
            ptw = None
            print("# pytorch_wavelets not installed: timing ours only")

    machine = {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "threads": args.threads,
        "torch": torch.__version__,
        "pytorch_wavelets": getattr(ptw, "__version__", None) if ptw else None,
        "python": platform.python_version(),
    }
    print(f"# {machine}")
    print(f"# input (1, {args.channels}, {args.size}, {args.size}) float32, median of {args.repeats} after "
          f"{args.warmup} warm-up")

    cases = []
    for biort, qshift in FILTERS:
        for name, ours, theirs in make_cases(args.channels, args.size, biort, qshift, ptw):
            if args.only is None or args.only in name:
                cases.append((name, biort, qshift, ours, theirs))
    for _ in range(args.warmup):
        for _, _, _, ours, theirs in cases:
            ours()
            if theirs:
                theirs()
    # Round robin over all cases (ours, then theirs, per case) so that a burst of load from other processes lands
    # on every case and on both implementations rather than on one.
    t_ours: list[list[float]] = [[] for _ in cases]
    t_theirs: list[list[float]] = [[] for _ in cases]
    for _ in range(args.repeats):
        for i, (_, _, _, ours, theirs) in enumerate(cases):
            t_ours[i].append(timed(ours))
            if theirs:
                t_theirs[i].append(timed(theirs))
    rows = []
    for i, (name, biort, qshift, _, theirs) in enumerate(cases):
        m_ours = statistics.median(t_ours[i])
        m_theirs = statistics.median(t_theirs[i]) if theirs else None
        rows.append({
            "case": name, "biort": biort, "qshift": qshift, "ours_ms": m_ours, "pytorch_wavelets_ms": m_theirs,
            "speedup": (m_theirs / m_ours) if m_theirs else None,
            "ours_min_ms": min(t_ours[i]), "pytorch_wavelets_min_ms": min(t_theirs[i]) if theirs else None,
            "ours_all_ms": t_ours[i], "pytorch_wavelets_all_ms": t_theirs[i],
        })

    print()
    print("| case | filters | ours (ms) | pytorch_wavelets (ms) | speedup (pw / ours) |")
    print("|---|---|---:|---:|---:|")
    for r in rows:
        pw = f"{r['pytorch_wavelets_ms']:.1f}" if r["pytorch_wavelets_ms"] is not None else "-"
        sp = f"{r['speedup']:.2f}x" if r["speedup"] is not None else "-"
        print(f"| {r['case']} | {r['biort']}/{r['qshift']} | {r['ours_ms']:.1f} | {pw} | {sp} |")

    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "args": vars(args), "results": rows}, f, indent=2)
        print(f"\n# wrote {args.json}")


if __name__ == "__main__":
    main()
