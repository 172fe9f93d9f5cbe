"""Two versions of the compiled CPU kernels side by side: the package's sources against another set (an earlier
commit's), timed round robin in one process on the maps of the quick video preset's final grid.

The DTCWT decode (``dtcwt_l1_synthesis``), its adjoint (``dtcwt_l1_analysis``, the decode's backward) and the TV
with its gradient (``total_variation_fused``) on the planes of a DaReNeRF field (density 24 / appearance 48
channels, six spatial and six spatio-temporal planes at ``--grid`` / ``--time-grid``, sizes rounded as the DaRe
planes round them: the planes of benchmarks/bench_tv.py) and, for the TV, on their coefficient maps and on
HexPlane's planes. Both builds get the same inputs and their outputs are compared (largest difference relative to
the largest value). Round robin (old, new, old, new ...) so that load from other processes hits both alike; a shared
machine's timings swing by 1.5x from one process to the next, which is why two builds are not compared in two
processes.

The other set is a folder holding the kernel files of the version to compare with, e.g.::

    mkdir -p /tmp/old && for f in dtcwt_cpu.cpp tv_cpu.cpp; do
        git show REV:darenerf_plugin/kernels/$f > /tmp/old/$f; done
    python benchmarks/bench_kernel_sources.py --old /tmp/old --threads 1 --repeats 15

Files missing from the folder are taken from the package (``simd_cpu.cpp`` is always compiled first).
"""

from __future__ import annotations

import argparse
import hashlib
from collections.abc import Callable
from pathlib import Path

import torch

import benchlib

from bench_tv import maps

from darenerf_plugin.kernels import native
from darenerf_plugin.utils import heap
from darenerf_plugin.wavelets.transform import _level1

FUNCTIONS = ["dtcwt_l1_synthesis", "dtcwt_l1_analysis", "total_variation_fused"]


def build(sources: list[Path], label: str):
    """One extension module from ``sources`` (concatenated, as kernels/native.py does)."""
    from torch.utils import cpp_extension

    src = "\n".join(p.read_text() for p in sources)
    name = f"bench_kernels_{label}_{hashlib.sha1(src.encode()).hexdigest()[:10]}"
    return cpp_extension.load_inline(name=name, cpp_sources=[src], functions=FUNCTIONS,
                                     extra_cflags=native.CFLAGS, extra_ldflags=["-fopenmp"], verbose=False)


def sources(folder: Path | None) -> list[Path]:
    """The package's kernel files, each replaced by ``folder``'s file of the same name where it has one."""
    out = []
    for p in native._SOURCES:
        alt = folder / p.name if folder is not None else None
        out.append(alt if alt is not None and alt.exists() else p)
    return out


def cases(mod, planes: list[torch.Tensor]) -> dict[str, Callable[[], list[torch.Tensor]]]:
    an, syn = _level1("near_sym_a", torch.float32, torch.device("cpu"))
    coefs = [mod.dtcwt_l1_analysis(p, an.two.contiguous(), an.four.contiguous()) for p in planes]

    def synthesis():
        return [mod.dtcwt_l1_synthesis(lo, hi, syn.two.contiguous(), syn.four.contiguous()) for lo, hi in coefs]

    def analysis():
        return [t for p in planes for t in mod.dtcwt_l1_analysis(p, an.two.contiguous(), an.four.contiguous())]

    def tv_planes():
        return [t for p in planes for t in mod.total_variation_fused(p, p.shape[0], p.shape[1], p.shape[2], 1,
                                                                      2.0, 1.0, True)]

    def tv_coefficients():
        out = []
        for lo, hi in coefs:
            out += mod.total_variation_fused(lo, lo.shape[0], lo.shape[1], lo.shape[2], 1, 2.0, 1.0, True)
            out += mod.total_variation_fused(hi, hi.shape[0] * 6, hi.shape[2], hi.shape[3], 2, 2.0, 1.0, True)
        return out

    return {"decode (synthesis)": synthesis, "decode backward (analysis)": analysis,
            "TV + gradient, planes": tv_planes, "TV + gradient, coefficient maps": tv_coefficients}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    benchlib.add_common_args(ap, repeats=15)
    ap.set_defaults(threads=1)
    ap.add_argument("--old", type=Path, required=True, help="folder with the kernel files to compare against")
    ap.add_argument("--grid", type=int, nargs=3, default=(141, 106, 139), help="spatial grid (X, Y, Z)")
    ap.add_argument("--time-grid", type=int, default=15, help="time texels of the spatio-temporal planes")
    args = ap.parse_args()
    device = benchlib.setup(args)
    if device.type != "cpu":
        raise SystemExit("the compiled kernels are CPU kernels: --device cpu")
    heap.configure("keep")
    mods = {"old": build(sources(args.old), "old"), "new": build(sources(None), "new")}
    torch.manual_seed(0)
    planes = [p[0] for p in maps(tuple(args.grid), args.time_grid)["planes"]]  # (C, H, W), as the kernels take
    fns = {label: cases(m, planes) for label, m in mods.items()}
    names = list(fns["new"])
    diffs = {}
    for n in names:
        a, b = fns["old"][n](), fns["new"][n]()
        scale = max(float(t.abs().max()) for t in a)
        diffs[n] = max(float((x - y).abs().max()) for x, y in zip(a, b)) / max(scale, 1e-30)
    samples = benchlib.round_robin({f"{n}/{label}": fns[label][n] for n in names for label in mods}, args.repeats,
                                   args.warmup, device)
    res = {"machine": benchlib.machine_info(device, args.threads), "grid": list(args.grid),
           "time_grid": args.time_grid, "old": str(args.old), "max_relative_difference": diffs,
           "cases": {c: benchlib.stats(v) for c, v in samples.items()}}
    rows = []
    for n in names:
        old, new = (1000 * res["cases"][f"{n}/{label}"]["median"] for label in ("old", "new"))
        rows.append([n, f"{old:.1f}", f"{new:.1f}", f"{old / new:.2f}x", f"{diffs[n]:.1e}"])
    print(benchlib.markdown_table(["kernel, one step's maps", "old ms", "new ms", "old / new", "max rel. diff"], rows))
    benchlib.write_json(args.json, res)


if __name__ == "__main__":
    main()
