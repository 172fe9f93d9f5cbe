"""bf16 autocast against fp32: training step time and training PSNR at equal steps, per method, on this device.

Two trainers per method with the same seed and config, one with ``--mixed-precision off`` and one with ``bf16``
(autocast of the forward pass, fp32 parameters, gradients and Adam state; the DTCWT and the compositing stay fp32),
stepped in alternate blocks of ``--block`` steps (off, bf16, off, bf16 ...) so that load from other processes
hits both alike. Reported: the mean step time of each, their ratio (bf16 / fp32, < 1: bf16 is faster), the CPU's
bf16 instructions (AVX512-BF16, AMX: without them bf16 matrix products are emulated on CPU), and the mean training
PSNR over the last quarter of the steps for each (the same rays in the same order, so their difference is the
precision's effect on the fit).

    python benchmarks/bench_mixed_precision.py --methods darenerf hexplane --steps 200 --block 10 --threads 1
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import benchlib
from darenerf_plugin.utils.cpu import bf16_instructions

REPO = Path(__file__).resolve().parents[1]


def run_method(method: str, args: argparse.Namespace, tmp: Path) -> dict:
    trainers = {p: benchlib.quick_trainer(method, args, tmp / f"{method}-{p}", ["--mixed-precision", p])
                for p in ("off", "bf16")}
    seconds, scalars = benchlib.step_in_blocks(trainers, args.steps, args.block, trainers["off"].device)
    skip = args.skip
    res = {"method": method}
    for p in trainers:
        res[f"ms_{p}"] = 1000 * float(np.mean(seconds[p][skip:]))
        psnr = [float(s["train_psnr"]) for s in scalars[p]]
        tail = psnr[-max(1, len(psnr) // 4):]
        res[f"train_psnr_{p}"] = float(np.mean(tail))
    res["ratio_bf16_over_fp32"] = res["ms_bf16"] / res["ms_off"]
    benchlib.release(trainers)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    benchlib.add_paired_training_args(ap, REPO / "scenes" / "twister")
    ap.add_argument("--skip", type=int, default=10, help="first steps left out of the mean step time (warm-up)")
    benchlib.add_common_args(ap, repeats=1)
    args = ap.parse_args()
    device = benchlib.setup(args)
    info = benchlib.machine_info(device, args.threads)
    info["cpu_bf16_instructions"] = list(bf16_instructions())
    rows = benchlib.per_method(args, run_method, "bench_mixed_precision_")
    print(f"\n{args.steps} steps per trainer, blocks of {args.block}, {args.threads} threads, {device} "
          f"({info['cpu']}; bf16 instructions: {', '.join(info['cpu_bf16_instructions']) or 'none'}); "
          f"load average at start {info.get('load_average_at_start')}")
    print(benchlib.markdown_table(
        ["method", "ms / step fp32", "ms / step bf16", "bf16 / fp32", "train PSNR fp32 (last quarter)",
         "train PSNR bf16"],
        [[r["method"], r["ms_off"], r["ms_bf16"], r["ratio_bf16_over_fp32"], r["train_psnr_off"],
          r["train_psnr_bf16"]] for r in rows]))
    benchlib.write_json(args.json, {"machine": info, "args": {k: str(v) for k, v in vars(args).items()},
                                    "results": rows})


if __name__ == "__main__":
    main()
