"""Benchmark: training throughput at the upstream configuration, measured by real training runs.

The upstream figures we compare with are ten minutes of the official code on this 2-core machine:
TensoRF (lego config) on toys, 261 iterations at batch 4096 (1,780 rays/s) and 1,482 at batch 1024 (2,530 rays/s);
HexPlane (D-NeRF slim config) on twister, 294 iterations at batch 4096 (2,010 rays/s) and 1,893 at batch 1024
(3,230 rays/s). In those ten minutes neither reaches its first upsampling (TensoRF at step 2000, HexPlane at 3000)
nor its first alpha-mask / emptiness update, so the configuration they ran is the paper preset's *initial*
one: TensoRF VM-192 at 128^3, HexPlane R 48/24 at 32^3 x T 16, samples per ray from the grid rule (step 0.5 voxel).

This script trains ``darenerf-train METHOD --preset paper --datamanager.batch-size B`` for ``--steps`` steps (fewer
than the first upsampling, so the configuration is exactly that one) in a subprocess, and reads the training
clock from the run's metrics.jsonl (evaluation excluded; we set no evaluation). rays/s = rays of the steps after
the first logged one / their training seconds, so start-up (JIT build, data loading) is not counted.

Those upstream figures are *recorded*: measured on 2026-12-13 on this 2-core machine, whose speed varies from day
to day. ``--upstream-dir DIR`` (TensoRF/ and HexPlane/ checkouts in DIR, fetched by the user; ``--upstream-python``
an interpreter with their dependencies) runs their code beside ours in this same command instead: for each case,
ours and theirs for ``--short`` iterations, then ``--long-runs`` times for ``--steps`` in mirrored order (ours,
theirs, theirs, ours), and each side's rays/s from the difference of its mean long and its short process's wall
clocks (``upstream_runs.py``), so both are timed alike over the same iterations, and a machine whose speed drifts
slows both alike.

Usage::

    python benchmarks/bench_upstream_training.py --threads 2 --json bench_upstream_training.json
    python benchmarks/bench_upstream_training.py --cases hexplane:1024 --steps 200
    python benchmarks/bench_upstream_training.py --cases tensorf:4096:0 tensorf:4096   # one pass vs automatic
    python benchmarks/bench_upstream_training.py --upstream-dir ../upstream \\
        --upstream-python ../upstream/venv/bin/python
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import upstream_runs
from benchlib import machine_info, markdown_table

import torch

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
DATA = {"tensorf": SHARED / "blender_static" / "toys", "hexplane": SHARED / "dnerf" / "twister"}
FALLBACK = {"hexplane": REPO / "scenes" / "twister"}
# upstream rays/s on this machine, recorded on 2026-12-13 (10 minutes of the official code)
RECORDED = "recorded 2026-12-13, this machine"
UPSTREAM_ITERS = {("tensorf", 4096): 261, ("tensorf", 1024): 1482, ("hexplane", 4096): 294, ("hexplane", 1024): 1893}
UPSTREAM = {k: n * k[1] / 600 for k, n in UPSTREAM_ITERS.items()}


def data_for(method: str) -> Path:
    path = DATA[method]
    if not path.is_dir() and method in FALLBACK:
        path = FALLBACK[method]
    if not path.is_dir():
        raise SystemExit(f"{method}: dataset {DATA[method]} not found")
    return path


def train_command(method: str, batch: int, steps: int, threads: int, device: str, chunk: int | None,
                  out: Path) -> list[str]:
    """Our ``darenerf-train`` at the upstream configuration: the paper preset at ``batch``, no evaluation or
    checkpoint before the end; ``chunk`` None keeps the default (automatic passes)."""
    cmd = [sys.executable, "-m", "darenerf_plugin.cli.train", method, "--data", str(data_for(method)),
           "--preset", "paper", "--max-steps", str(steps), "--threads", str(threads), "--device", device,
           "--datamanager.batch-size", str(batch), "--eval-every", str(10 * steps),
           "--checkpoint-every", str(10 * steps), "--output-dir", str(out)]
    return cmd + (["--train-chunk", str(chunk)] if chunk is not None else [])


def run_case(method: str, batch: int, steps: int, threads: int, log_every: int, device: str,
             chunk: int | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        cmd = train_command(method, batch, steps, threads, device, chunk, run) + ["--log-every", str(log_every)]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
        rows = [r for r in rows if "wall_seconds" in r and "loss" in r]
        first, last = rows[0], rows[-1]
        seconds = last["wall_seconds"] - first["wall_seconds"]
        rays = (last["step"] - first["step"]) * batch
        events = (run / "events.log").read_text()
    assert "upsample" not in events, "the run upsampled: use fewer --steps"
    ours = rays / seconds
    up = UPSTREAM.get((method, batch))
    return {"method": method, "batch": batch, "train_chunk": chunk, "steps": steps,
            "timed_steps": last["step"] - first["step"],
            "seconds": seconds, "rays_per_s": ours, "upstream_rays_per_s": up,
            "speedup": ours / up if up else None, "samples_per_ray": last.get("samples_per_ray")}


def ours_timed(method: str, batch: int, steps: int, threads: int, device: str, chunk: int | None) -> float:
    """Wall seconds of one whole ``darenerf-train`` process (the side-by-side mode times both codes so)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = train_command(method, batch, steps, threads, device, chunk, Path(tmp) / "run") + ["--eval-images", "1"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        seconds = time.perf_counter() - t0
        if proc.returncode != 0:
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise SystemExit(f"darenerf-train failed ({' '.join(cmd)}):\n{tail}")
        return seconds


def side_by_side(method: str, batch: int, short: int, long: int, args: argparse.Namespace, chunk: int | None,
                 theirs: upstream_runs.UpstreamCode) -> dict:
    """Ours and theirs for ``short`` iterations, then ``args.long_runs`` times for ``long`` in mirrored order (ours,
    theirs, theirs, ours, ...: a machine whose speed drifts over the half hour slows both alike); rays/s from the
    difference of the mean long and the short process seconds."""
    # one untimed step of ours first: a fresh install builds its native kernels on the first run (cached after)
    ours_timed(method, batch, 1, args.threads, args.device, chunk)
    run = {"ours": lambda n: ours_timed(method, batch, n, args.threads, args.device, chunk),
           "theirs": lambda n: theirs.seconds(method, data_for(method), batch, n)}
    short_s = {side: run[side](short) for side in ("ours", "theirs")}
    long_s: dict[str, list[float]] = {"ours": [], "theirs": []}
    for i in range(args.long_runs):
        for side in (("ours", "theirs") if i % 2 == 0 else ("theirs", "ours")):
            long_s[side].append(run[side](long))
    rate = {side: batch * (long - short) / (sum(long_s[side]) / len(long_s[side]) - short_s[side]) for side in run}
    return {"method": method, "batch": batch, "train_chunk": chunk, "steps": long, "timed_steps": long - short,
            "ours_process_seconds": {"short": short_s["ours"], "long": long_s["ours"]},
            "upstream_process_seconds": {"short": short_s["theirs"], "long": long_s["theirs"]},
            "rays_per_s": rate["ours"], "upstream_rays_per_s": rate["theirs"],
            "speedup": rate["ours"] / rate["theirs"], "upstream": "measured in this command",
            "upstream_commit": theirs.commit(method), "torchvision_standin": theirs.standin, "samples_per_ray": None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="+", default=["tensorf:4096", "tensorf:1024", "hexplane:4096", "hexplane:1024"],
                    help="METHOD:BATCH pairs (default passes: --train-chunk -1), or METHOD:BATCH:CHUNK to pass "
                         "--train-chunk CHUNK (0 = the whole batch in one pass; the same step either way)")
    ap.add_argument("--steps", type=int, default=None,
                    help="steps per case (default: the upstream's iteration count in its ten minutes, so both "
                         "average over the same phase of training: step time grows as the density fills in and "
                         "colour is evaluated at more samples; ~20 minutes for the four cases)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--upstream-dir", type=Path, default=None,
                    help="folder holding TensoRF/ and HexPlane/ checkouts of the official codes: run them beside "
                         "ours in this command (else their recorded figures are shown, labelled so)")
    ap.add_argument("--upstream-python", default=sys.executable,
                    help="interpreter with the official codes' dependencies (default: this one)")
    ap.add_argument("--short", type=int, default=None,
                    help="with --upstream-dir: the shorter of the two runs per side (default: a fifth of --steps)")
    ap.add_argument("--long-runs", type=int, default=2,
                    help="with --upstream-dir: runs of the full length per side, in mirrored order (1: one each)")
    args = ap.parse_args()
    theirs = (upstream_runs.UpstreamCode(args.upstream_dir, args.upstream_python, args.threads)
              if args.upstream_dir else None)
    results = []
    try:
        for case in args.cases:
            method, batch, *rest = case.split(":")
            chunk = int(rest[0]) if rest else None
            steps = args.steps or UPSTREAM_ITERS.get((method, int(batch)), 200)
            if theirs is not None:
                r = side_by_side(method, int(batch), args.short or max(1, steps // 5), steps, args, chunk, theirs)
            else:
                r = run_case(method, int(batch), steps, args.threads, log_every=10, device=args.device, chunk=chunk)
                r["upstream"] = RECORDED if r["upstream_rays_per_s"] else None
            label = "auto" if chunk is None else chunk
            print(f"{method} batch {batch} train_chunk {label}: {r['rays_per_s']:.0f} rays/s over {r['timed_steps']} "
                  "steps" + (f", upstream {r['upstream_rays_per_s']:.0f} ({r['upstream']})" if r["upstream"] else ""),
                  flush=True)
            results.append(r)
    finally:
        if theirs is not None:
            theirs.close()
    table = markdown_table(["method", "batch", "--train-chunk", "timed steps", "samples/ray", "ours rays/s",
                            "upstream rays/s", "upstream figure", "ours / upstream"],
                           [[r["method"], r["batch"], "auto" if r["train_chunk"] is None else r["train_chunk"],
                             r["timed_steps"], r["samples_per_ray"] or "-", f"{r['rays_per_s']:.0f}",
                             f"{r['upstream_rays_per_s']:.0f}" if r["upstream_rays_per_s"] else "-",
                             r["upstream"] or "-", f"{r['speedup']:.2f}x" if r["speedup"] else "-"]
                            for r in results])
    print(table)
    if args.json:
        dev = torch.device("cuda" if args.device == "cuda" else "cpu")
        args.json.write_text(json.dumps({"machine": machine_info(dev, args.threads), "results": results}, indent=2))


if __name__ == "__main__":
    main()
