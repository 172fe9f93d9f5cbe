"""The occupancy-grid lookup: the compiled kernel (kernels/occupancy_cpu.cpp) against its PyTorch twin
(``OccupancyGrid.query_reference``), in real training steps and renders.

Two trainers per method with the same seed and config, one looking the occupancy up with the kernel and one with
the twin, the grid first updated at step ``--update-step`` (so that the lookup runs; the preset's later updates
follow), stepped in alternate blocks of ``--block`` steps so that load from other processes hits both alike.
Reported: the mean step time of each after the update, their ratio, whether the two trainers' logged losses are
identical (the lookups agree bit for bit, so they must be), and the rays/s of rendering ``--render-images`` test
images with each lookup (round robin, the trainer's model at the end).

    python benchmarks/bench_occupancy_query.py --data ../shared/data/plenoptic/kitchen --methods darenerf hexplane \
        --steps 200 --block 10 --threads 1
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

import benchlib

REPO = Path(__file__).resolve().parents[1]


def use_reference(model: Any) -> None:
    """Make the model's occupancy grid look up with the PyTorch twin (:func:`use_kernel` undoes it)."""
    occ = model.occupancy
    occ.query = lambda x, valid=None: occ.query_reference(x) if valid is None else valid & occ.query_reference(x)


def use_kernel(model: Any) -> None:
    model.occupancy.__dict__.pop("query", None)  # the class's own lookup again


def trainer_for(method: str, args: argparse.Namespace, out: Path, reference: bool):
    def first_update(cfg: Any) -> None:
        cfg.model.occupancy.update_steps = tuple(sorted({args.update_step, *cfg.model.occupancy.update_steps}))

    tr = benchlib.quick_trainer(method, args, out, edit=first_update)
    if reference:
        use_reference(tr.model)
    return tr


def run_method(method: str, args: argparse.Namespace, tmp: Path) -> dict:
    import torch

    trainers = {name: trainer_for(method, args, tmp / f"{method}-{name}", name == "reference")
                for name in ("kernel", "reference")}
    device = trainers["kernel"].device
    seconds, scalars = benchlib.step_in_blocks(trainers, args.steps, args.block, device, args.update_step)
    losses = {name: [float(s["loss"]) for s in scalars[name]] for name in trainers}
    res: dict[str, Any] = {"method": method, "occupancy_active": bool(trainers["kernel"].model.occupancy.active)}
    for name in trainers:
        res[f"ms_{name}"] = 1000 * float(np.mean(seconds[name]))
    res["ratio_reference_over_kernel"] = res["ms_reference"] / res["ms_kernel"]
    res["losses_identical"] = losses["kernel"] == losses["reference"]
    if args.render_images:
        model, dm = trainers["kernel"].model, trainers["kernel"].pipeline.datamanager
        batches = [dm.eval_image(i)[0] for i in range(min(args.render_images, dm.num_eval_images()))]
        rays = sum(len(b) for b in batches)
        times: dict[str, list[float]] = {"kernel": [], "reference": []}
        with torch.no_grad():
            for rep in range(args.warmup + args.repeats):
                for name in times:
                    if name == "reference":
                        use_reference(model)
                    t0 = time.perf_counter()
                    for b in batches:
                        model.render(b)
                    benchlib.sync(device)
                    if rep >= args.warmup:
                        times[name].append(time.perf_counter() - t0)
                    use_kernel(model)
        for name, s in times.items():
            res[f"render_rays_per_sec_{name}"] = rays / statistics.median(s)
    benchlib.release(trainers)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    benchlib.add_paired_training_args(ap, REPO / "scenes" / "twister")
    ap.add_argument("--update-step", type=int, default=20, help="step of the first occupancy update")
    ap.add_argument("--render-images", type=int, default=1, help="test images rendered with each lookup (0: none)")
    benchlib.add_common_args(ap, repeats=3)
    args = ap.parse_args()
    device = benchlib.setup(args)
    info = benchlib.machine_info(device, args.threads)
    rows = benchlib.per_method(args, run_method, "bench_occupancy_query_")
    print(f"\n{args.data.name}: {args.steps} steps per trainer (timed after the update at step {args.update_step}), "
          f"blocks of {args.block}, {args.threads} threads, {device}; load average at start "
          f"{info.get('load_average_at_start')}")
    print(benchlib.markdown_table(
        ["method", "ms / step, kernel", "ms / step, twin", "twin / kernel", "losses identical",
         "render rays/s, kernel", "render rays/s, twin"],
        [[r["method"], r["ms_kernel"], r["ms_reference"], r["ratio_reference_over_kernel"], r["losses_identical"],
          r.get("render_rays_per_sec_kernel"), r.get("render_rays_per_sec_reference")] for r in rows]))
    benchlib.write_json(args.json, {"machine": info, "args": {k: str(v) for k, v in vars(args).items()},
                                    "results": rows})


if __name__ == "__main__":
    main()
