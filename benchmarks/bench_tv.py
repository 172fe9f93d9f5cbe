"""The TV loss of one training step: the compiled kernel (kernels/tv_cpu.cpp) against its PyTorch twin
(``total_variation_reference``), on the maps a field's TV acts on: HexPlane's planes (the decoded planes, the same
maps for DaReNeRF's ``tv-on planes``) and DaReNeRF's coefficient maps (``tv-on coefficients``: the lowpass maps
and the subband maps).

The field is the quick video preset's (density 24 / appearance 48 channels per plane, six spatial and six
spatio-temporal planes) at its final grid (``--grid``, ``--time-grid``). Each timing is value and gradient (forward
and backward to the maps, which are leaves here, so the decode is not in it), the four variants round robin,
``--repeats`` rounds after ``--warmup``, median per variant, with the CPU heap the trainer sets (``--cpu-heap keep``).

    python benchmarks/bench_tv.py --threads 1 --grid 141 106 139 --time-grid 15 --repeats 15
"""

from __future__ import annotations

import argparse

import torch

import benchlib

from darenerf_plugin.kernels import native
from darenerf_plugin.kernels.regularizers import total_variation, total_variation_reference
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.utils import heap

PAIRS = ((0, 1), (0, 2), (1, 2))  # XY, XZ, YZ of (X, Y, Z); their spatio-temporal partners pair the third axis with T


def maps(grid: tuple[int, int, int], time_grid: int, channels=(24, 48)) -> dict[str, list[torch.Tensor]]:
    """The TV maps of both domains: decoded planes and their level-1 DTCWT coefficient maps."""
    size = DarePlaneConfig().round_size
    planes = []
    for c in channels:
        for a, b in PAIRS:
            planes.append(0.1 * torch.randn(1, c, size(grid[b]), size(grid[a])))
        for a in range(3):
            planes.append(0.1 * torch.randn(1, c, size(time_grid), size(grid[2 - a])))
    dare = DarePlaneConfig(tv_on="coefficients").setup(init_planes=planes)
    coefficients = [m.detach() for i, p in enumerate(planes) for m in dare.tv_maps(i, p)]
    return {"planes": planes, "coefficients": coefficients}


def tv_step(fn, leaves: list[torch.Tensor]) -> None:
    xs = [x.detach().requires_grad_() for x in leaves]
    sum(fn(x, 2.0) for x in xs).backward()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    benchlib.add_common_args(ap, repeats=15)
    ap.set_defaults(threads=1)
    ap.add_argument("--grid", type=int, nargs=3, default=(141, 106, 139), help="spatial grid (X, Y, Z)")
    ap.add_argument("--time-grid", type=int, default=15, help="time texels of the spatio-temporal planes")
    args = ap.parse_args()
    device = benchlib.setup(args)
    heap.configure("keep")
    # on CUDA total_variation is the twin itself; the kernel is CPU-only
    fns = {"kernel": total_variation, "reference": total_variation_reference}
    if device.type == "cpu" and not native.available():
        raise SystemExit("the compiled kernel could not be built here (see the warning above)")
    torch.manual_seed(0)
    m = {d: [x.to(device) for x in xs] for d, xs in maps(tuple(args.grid), args.time_grid).items()}
    cases = {f"{d}/{k}": (lambda f=fns[k], xs=m[d]: tv_step(f, xs)) for d in m for k in fns}
    samples = benchlib.round_robin(cases, args.repeats, args.warmup, device)
    res = {"machine": benchlib.machine_info(device, args.threads), "grid": list(args.grid),
           "time_grid": args.time_grid, "values": {d: sum(x.numel() for x in m[d]) for d in m},
           "cases": {c: benchlib.stats(v) for c, v in samples.items()}}
    rows = []
    for d in m:
        kern, ref = (1000 * res["cases"][f"{d}/{k}"]["median"] for k in ("kernel", "reference"))
        rows.append([d, f"{res['values'][d] / 1e6:.1f} M", f"{kern:.1f}", f"{ref:.1f}", f"{ref / kern:.2f}x"])
    print(benchlib.markdown_table(["maps", "values", "kernel ms", "reference ms", "reference / kernel"], rows))
    benchlib.write_json(args.json, res)


if __name__ == "__main__":
    main()
