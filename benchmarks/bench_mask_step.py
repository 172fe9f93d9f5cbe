"""DaReNeRF-S's step with the one-pass straight-through mask against MWN's expression, in one process.

The one-pass mask runs through the compiled CPU kernel (``kernels/mask_cpu.cpp``) and, as a third case, through
its PyTorch ops.

A finished DaReNeRF-S run (and, optionally, a DaReNeRF run for the step ratio) is resumed from its newest
checkpoint (copies in a temporary folder; the runs are not touched), and its steps alternate between the mask
implementations (``planes.masks.straight_through_mask`` and ``straight_through_mask_reference``, which give the
same values and gradients to the bit, so the trajectory is one run's): machine load hits both alike. Reported
are the median step of each and the median of the per-round ratios.

    python benchmarks/bench_mask_step.py --run OUT/shelf/runs/darenerf-s --dense OUT/shelf/runs/darenerf \\
        --rounds 30 --threads 2
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import benchlib


def _step(trainer: Any) -> float:
    start = time.perf_counter()
    trainer.train_step()
    trainer.step += 1
    return time.perf_counter() - start


def measure(run: Path, dense: Path | None, rounds: int, warmup: int, threads: int) -> dict[str, Any]:
    import torch

    from darenerf_plugin.planes import dare, masks

    torch.set_num_threads(threads)
    work = Path(tempfile.mkdtemp(prefix="bench_mask_step_"))
    native_check = masks._native
    # (mask function, whether the compiled kernel may take it)
    variants = {"one-pass": (masks.straight_through_mask, True),
                "one-pass, PyTorch ops": (masks.straight_through_mask, False),
                "reference": (masks.straight_through_mask_reference, False)}
    times: dict[str, list[float]] = {k: [] for k in (*variants, *(["darenerf"] if dense else []))}
    try:
        masked = benchlib.resumed_trainer(run, work / "s", threads)
        plain = benchlib.resumed_trainer(dense, work / "d", threads) if dense is not None else None
        for r in range(warmup + rounds):
            for name, (fn, compiled) in variants.items():
                dare.straight_through_mask = fn
                masks._native = native_check if compiled else (lambda *_: False)
                t = _step(masked)
                if r >= warmup:
                    times[name].append(t)
            if plain is not None:
                t = _step(plain)
                if r >= warmup:
                    times["darenerf"].append(t)
    finally:
        dare.straight_through_mask = masks.straight_through_mask
        masks._native = native_check
        shutil.rmtree(work, ignore_errors=True)
    med = {k: 1e3 * statistics.median(v) for k, v in times.items()}
    out: dict[str, Any] = {"run": str(run), "dense": str(dense) if dense else None, "threads": threads,
                           "rounds": rounds, "warmup": warmup, "median_ms": med,
                           "reference_over_one_pass": statistics.median(
                               [a / b for a, b in zip(times["reference"], times["one-pass"])])}
    if dense is not None:
        for name in variants:
            out[f"{name}_over_darenerf"] = statistics.median(
                [a / b for a, b in zip(times[name], times["darenerf"])])
    return out


def variants_of(res: dict[str, Any]) -> list[str]:
    return [k for k in res["median_ms"] if k != "darenerf"]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished DaReNeRF-S run folder")
    ap.add_argument("--dense", type=Path, default=None, help="a DaReNeRF run folder, for the step ratio")
    ap.add_argument("--rounds", type=int, default=30, help="timed rounds (one step of each per round)")
    ap.add_argument("--warmup", type=int, default=3, help="untimed rounds first")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    ap.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = ap.parse_args(argv)
    res = measure(args.run, args.dense, args.rounds, args.warmup, args.threads)
    print("| mask | median step ms |\n|---|---:|")
    for k, v in res["median_ms"].items():
        print(f"| {k} | {v:.1f} |")
    print(f"reference / one-pass (median per round): {res['reference_over_one_pass']:.3f}")
    for k in variants_of(res):
        if f"{k}_over_darenerf" in res:
            print(f"DaReNeRF-S ({k}) / DaReNeRF: {res[f'{k}_over_darenerf']:.3f}")
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
