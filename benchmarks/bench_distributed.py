"""Benchmark: data-parallel training with torchrun -- rays/s for 1, 2, ... processes, and the gradient sync chosen
(one explicit all-reduce after the step) against DistributedDataParallel on the same model and batch.

``throughput``: ``torchrun --standalone --nproc-per-node N --no-python darenerf-train METHOD ...`` for each
``NxT`` in ``--runs`` (N processes of T threads each), the same global batch; rays/s is the median of the logged
per-step rate (global batch / step time, the all-reduce included) after ``--warmup`` steps.

``sync``: the script relaunches itself under torchrun with N = 2; each rank builds the method's trainer on the
scene and times single-pass steps (forward, backward, gradient averaging, Adam) alternately with (a) the trainer's
own ``distributed.sync_step`` (one flat all-reduce of every gradient plus the step flags) and (b) the model wrapped
in ``DistributedDataParallel`` (bucketed all-reduces overlapped with backward). Same batch, same parameters.

Usage::

    python benchmarks/bench_distributed.py --method darenerf --steps 40 --json bench_distributed.json
    python benchmarks/bench_distributed.py --sections sync --method hexplane --repeats 20
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import benchlib

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO / "scenes" / "twister"
BIN = Path(sys.executable).parent


def _train_args(a: argparse.Namespace, out: Path, threads: int) -> list[str]:
    return [a.method, "--data", str(a.data), "--output-dir", str(out), "--max-steps", str(a.steps),
            "--threads", str(threads), "--datamanager.batch-size", str(a.batch), "--log-every", "1",
            "--checkpoint-every", str(10 * a.steps), "--eval-images", "1", *a.extra]


def throughput(a: argparse.Namespace) -> list[dict]:
    rows = []
    for spec in a.runs:
        n, threads = (int(v) for v in spec.split("x"))
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            cmd = [str(BIN / "torchrun"), "--standalone", "--nproc-per-node", str(n), "--no-python",
                   str(BIN / "darenerf-train"), *_train_args(a, out, threads)]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": str(threads)})
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise SystemExit(f"{n} processes: training failed\n{proc.stderr[-2000:]}")
            logged = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
            rates = [m["rays_per_sec"] for m in logged if "rays_per_sec" in m and m["step"] > a.warmup]
        rows.append({"processes": n, "threads_each": threads, "batch": a.batch,
                     "rays_per_sec": statistics.median(rates), "steps_timed": len(rates), "wall_s": round(wall, 1)})
        print(f"  {n} process(es) x {threads} thread(s): {rows[-1]['rays_per_sec']:.0f} rays/s "
              f"(median of {len(rates)} steps; whole command {wall:.0f} s)", flush=True)
    return rows


def sync(a: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "sync.json"
        cmd = [str(BIN / "torchrun"), "--standalone", "--nproc-per-node", "2", sys.argv[0], "--worker",
               "--worker-out", str(res), "--method", a.method, "--data", str(a.data), "--batch", str(a.batch),
               "--repeats", str(a.repeats), "--warmup", str(a.warmup), "--total-threads", str(a.total_threads),
               "--extra", *a.extra]
        proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        if proc.returncode != 0:
            raise SystemExit(f"sync benchmark failed\n{proc.stderr[-3000:]}")
        out = json.loads(res.read_text())
    for k in ("allreduce", "ddp"):
        print(f"  {k:<10} step {out[k]['median'] * 1e3:.1f} ms (median of {out[k]['n']})", flush=True)
    return out


def worker(a: argparse.Namespace) -> None:
    """One rank of the sync comparison (run by torchrun)."""
    import torch
    from torch.nn.parallel import DistributedDataParallel

    from darenerf_plugin.cli.train import build_config
    from darenerf_plugin.engine import distributed as ddp
    from darenerf_plugin.engine.trainer import Trainer

    rank = int(os.environ["RANK"])
    threads = max(1, a.total_threads // 2)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = build_config(a.method, ["--data", str(a.data), "--output-dir", str(Path(tmp) / "run"),
                                      "--threads", str(threads), "--datamanager.batch-size", str(a.batch),
                                      "--train-chunk", "0", *a.extra])
        tr = Trainer(cfg, quiet=True)
        model, dm = tr.model, tr.datamanager
        wrapped = DistributedDataParallel(model, find_unused_parameters=True)
        params = [p for g in tr.optimizer.param_groups for p in g["params"]]

        def step(kind: str, i: int) -> float:
            tr._seed_rank_streams()
            batch = dm.next_batch(i, tr.rank_batch)
            tr.optimizer.zero_grad(set_to_none=True)
            t0 = time.perf_counter()
            out = (wrapped if kind == "ddp" else model)(batch)
            losses = model.losses(out, batch, 1.0)
            sum(losses.values()).backward()
            if kind == "allreduce":
                ddp.sync_step(tr.dist, params, True, False, [float(losses["mse"].detach())], 0.0)
            tr.optimizer.step()
            return time.perf_counter() - t0

        times: dict[str, list[float]] = {"allreduce": [], "ddp": []}
        for i in range(a.warmup + a.repeats):
            for kind in ("allreduce", "ddp"):  # alternate, so load from other processes hits both alike
                dt = step(kind, i)
                if i >= a.warmup:
                    times[kind].append(dt)
        nparams = sum(p.numel() for p in params)
        if rank == 0:
            res = {k: {"median": statistics.median(v), "n": len(v)} for k, v in times.items()}
            res.update(method=a.method, batch=a.batch, parameters=nparams, threads_each=threads)
            Path(a.worker_out).write_text(json.dumps(res))
        ddp.shutdown(tr.dist)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", nargs="+", default=["throughput", "sync"], choices=["throughput", "sync"])
    ap.add_argument("--method", default="darenerf")
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--runs", nargs="+", default=["1x1", "1x2", "2x1"],
                    help="throughput runs as PROCESSESxTHREADS (threads per process)")
    ap.add_argument("--total-threads", type=int, default=2, help="CPU threads of the sync section, split over its 2 processes")
    ap.add_argument("--batch", type=int, default=4096, help="global rays per step")
    ap.add_argument("--steps", type=int, default=40, help="training steps per throughput run")
    ap.add_argument("--warmup", type=int, default=5, help="untimed first steps")
    ap.add_argument("--repeats", type=int, default=10, help="timed steps per variant (sync section)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="further darenerf-train options")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        worker(a)
        return
    import torch

    result = {"machine": benchlib.machine_info(torch.device("cpu"), a.total_threads), "method": a.method,
              "data": str(a.data), "batch": a.batch}
    if "throughput" in a.sections:
        print(f"throughput ({a.method}, batch {a.batch}):")
        result["throughput"] = throughput(a)
    if "sync" in a.sections:
        print(f"gradient sync, 2 processes ({a.method}, batch {a.batch}):")
        result["sync"] = sync(a)
    benchlib.write_json(a.json, result)


if __name__ == "__main__":
    main()
