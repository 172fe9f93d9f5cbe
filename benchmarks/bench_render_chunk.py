"""Rendering speed against the chunk size, on a trained run: rays/s of its test images rendered with each
``--chunks`` value (-1: the automatic chunk, ``Model.render_chunk``), timed round robin (chunk A, B, C, A, B, C
...) so that load from other processes hits them alike; and, for scale, the training rays/s of the same run
(the median of its logged ``rays_per_sec``, measured during training with the run's own threads and load).

    python benchmarks/bench_render_chunk.py --run RUN [RUN ...] --chunks -1 1024 8192 --images 4 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import benchlib


def logged_train_rays_per_sec(run: Path) -> float | None:
    values = []
    for line in (run / "metrics.jsonl").read_text().splitlines():
        if line.strip():
            rate = json.loads(line).get("rays_per_sec")
            if rate:
                values.append(float(rate))
    return statistics.median(values) if values else None


def bench_run(run: Path, args: argparse.Namespace) -> dict:
    import torch

    loaded, model, batches = benchlib.load_test_batches(run, args.device, args.images)
    rays = sum(len(b) for b in batches)
    device = next(model.parameters()).device
    seconds: dict[int, list[float]] = {c: [] for c in args.chunks}
    with torch.no_grad():
        for rep in range(args.warmup + args.repeats):
            for c in args.chunks:
                t0 = time.perf_counter()
                for b in batches:
                    model.render(b, chunk=c)
                benchlib.sync(device)
                if rep >= args.warmup:
                    seconds[c].append(time.perf_counter() - t0)
    res = {"run": str(run), "method": loaded.config.method_name, "rays": rays,
           "auto_chunk": model.render_chunk(device), "samples_per_ray": model.samples_per_ray(),
           "train_rays_per_sec_logged": logged_train_rays_per_sec(run)}
    res["render_rays_per_sec"] = {str(c): rays / statistics.median(s) for c, s in seconds.items()}
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, nargs="+", required=True, help="trained run folders")
    ap.add_argument("--chunks", type=int, nargs="+", default=[-1, 1024, 8192], help="rays per chunk (-1: automatic)")
    ap.add_argument("--images", type=int, default=4, help="test images per run (evenly spaced)")
    benchlib.add_common_args(ap, repeats=3)
    args = ap.parse_args()
    device = benchlib.setup(args)
    info = benchlib.machine_info(device, args.threads)
    rows = [bench_run(r, args) for r in args.run]
    print(f"\n{args.threads} threads, {device}; load average at start {info.get('load_average_at_start')}")
    head = ["run", "method", "samples / ray", "auto chunk"] + [f"rays/s, chunk {c}" for c in args.chunks] + \
        ["training rays/s (logged)"]
    print(benchlib.markdown_table(head, [[Path(r["run"]).name, r["method"], r["samples_per_ray"], r["auto_chunk"],
                                          *[r["render_rays_per_sec"][str(c)] for c in args.chunks],
                                          r["train_rays_per_sec_logged"]] for r in rows]))
    benchlib.write_json(args.json, {"machine": info, "args": {k: str(v) for k, v in vars(args).items()},
                                    "results": rows})


if __name__ == "__main__":
    main()
