"""Shared helpers of the benchmark scripts: machine description, synchronised timing, peak memory, tables, fits.

Not a test module and not part of the package: the scripts import it from their own folder
(``python benchmarks/bench_throughput.py`` puts ``benchmarks/`` on sys.path).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import torch


def add_common_args(ap: argparse.ArgumentParser, repeats: int = 5) -> None:
    """The flags every benchmark script takes."""
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (CPU)")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where to run")
    ap.add_argument("--repeats", type=int, default=repeats, help="timed runs per case (median reported)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed runs per case first")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")


def setup(args: argparse.Namespace) -> torch.device:
    torch.set_num_threads(args.threads)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device here")
    return torch.device(args.device)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(device: torch.device, threads: int) -> dict[str, Any]:
    info: dict[str, Any] = {"cpu": cpu_model(), "logical_cpus": os.cpu_count(), "threads": threads,
                            "torch": torch.__version__, "python": platform.python_version(), "device": str(device)}
    try:
        info["load_average_at_start"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        pass
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], Any], device: torch.device) -> float:
    """Seconds of one call, synchronised on CUDA."""
    sync(device)
    t0 = time.perf_counter()
    fn()
    sync(device)
    return time.perf_counter() - t0


def round_robin(cases: dict[str, Callable[[], Any]], repeats: int, warmup: int,
                device: torch.device) -> dict[str, list[float]]:
    """Seconds of every case per round, the cases in turn within each round (A, B, C, A, B, C ...) so that load
    from other processes hits them alike; ``warmup`` untimed rounds first."""
    for _ in range(warmup):
        for fn in cases.values():
            fn()
    samples: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            samples[name].append(timed(fn, device))
    return samples


def stats(samples: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(samples), "min": min(samples), "max": max(samples), "n": len(samples),
            "samples": samples}


def loglog_slope(xs: list[float], ys: list[float]) -> float | None:
    """Least-squares slope of log(y) against log(x): 1.0 = linear growth, 2.0 = quadratic."""
    pts = [(math.log(x), math.log(y)) for x, y in zip(xs, ys) if x > 0 and y > 0]
    if len(pts) < 2:
        return None
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx > 0 else None


def rss_bytes() -> int:
    """Current resident set size of this process."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


class PeakMemory:
    """Peak memory while a block runs: process RSS sampled every ``interval`` s on CPU (the peak of the whole
    process, so it includes everything else alive), ``torch.cuda.max_memory_allocated`` on CUDA."""

    def __init__(self, device: torch.device, interval: float = 0.002):
        self.device, self.interval = device, interval
        self.peak = 0
        self.start = 0

    @contextmanager
    def measure(self) -> Iterator["PeakMemory"]:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self.start = torch.cuda.memory_allocated(self.device)
            yield self
            torch.cuda.synchronize(self.device)
            self.peak = max(self.peak, torch.cuda.max_memory_allocated(self.device))
            return
        self.start = rss_bytes()
        stop = threading.Event()
        peak = [self.start]

        def sample() -> None:
            while not stop.is_set():
                peak[0] = max(peak[0], rss_bytes())
                stop.wait(self.interval)

        th = threading.Thread(target=sample, daemon=True)
        th.start()
        try:
            yield self
        finally:
            stop.set()
            th.join()
            self.peak = max(self.peak, peak[0], rss_bytes())


def markdown_table(headers: list[str], rows: list[list[Any]]) -> str:
    def cell(v: Any) -> str:
        if v is None:
            return "—"
        if isinstance(v, float):
            return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.3e}"
        return str(v)

    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def logged(run: Path, key: str) -> dict[int, float]:
    """A scalar of a run's metrics.jsonl at each logged step (the final-evaluation record, which repeats the last
    step, left out)."""
    out: dict[int, float] = {}
    for line in (Path(run) / "metrics.jsonl").read_text().splitlines():
        if line.strip():
            rec = json.loads(line)
            if key in rec and "final" not in rec:
                out[int(rec["step"])] = float(rec[key])
    return out


def load_test_batches(run: Path, device: str, images: int) -> tuple[Any, Any, list[Any]]:
    """A trained run loaded for rendering: (the loaded run, its model in eval mode, the ray batches of ``images``
    evenly spaced test images)."""
    from darenerf_plugin.engine.evaluate import evenly_spaced
    from darenerf_plugin.engine.loading import load_run

    loaded = load_run(run, device=device)
    model, dm = loaded.pipeline.model, loaded.pipeline.datamanager
    model.eval()
    return loaded, model, [dm.eval_image(i)[0] for i in evenly_spaced(dm.num_eval_images(), images)]


def add_paired_training_args(ap: argparse.ArgumentParser, default_data: Path) -> None:
    """The flags of the benchmarks that step two trainers of one method in alternate blocks."""
    ap.add_argument("--data", type=Path, default=default_data, help="dataset folder")
    ap.add_argument("--methods", nargs="+", default=["darenerf", "hexplane"], help="registered methods")
    ap.add_argument("--steps", type=int, default=200, help="training steps per trainer")
    ap.add_argument("--block", type=int, default=10, help="steps of one trainer before switching to the other")
    ap.add_argument("--seed", type=int, default=0)


def quick_trainer(method: str, args: argparse.Namespace, out: Path, extra: Sequence[str] = (),
                  edit: Callable[[Any], None] | None = None) -> Any:
    """A quiet Trainer of ``method`` with the quick preset on ``args.data`` (``args``: steps, threads, device, seed),
    no checkpoints, one evaluation image; ``extra`` CLI flags, and ``edit`` applied to the config before it is
    built."""
    from darenerf_plugin.cli.train import build_config
    from darenerf_plugin.engine.trainer import Trainer

    cfg = build_config(method, ["--data", str(args.data), "--output-dir", str(out), "--preset", "quick",
                                "--max-steps", str(args.steps), "--threads", str(args.threads), "--device",
                                args.device, "--seed", str(args.seed), "--checkpoint-every", str(10**9),
                                "--eval-images", "1", *extra])
    if edit is not None:
        edit(cfg)
    return Trainer(cfg, quiet=True)


def resumed_trainer(run: Path, copy: Path, threads: int) -> Any:
    """A trainer resumed from a copy of the finished ``run`` at ``copy`` (the run itself is not touched), where it
    ended, on ``threads`` threads."""
    import dataclasses
    import shutil

    from darenerf_plugin.engine.run_dir import load_run_config
    from darenerf_plugin.engine.trainer import Trainer

    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("tensorboard", "train.lock", "*.mp4", "renders"))
    cfg = dataclasses.replace(load_run_config(copy), output_dir=copy, resume=True, threads=threads)
    return Trainer(cfg, quiet=True)


def step_in_blocks(trainers: dict[str, Any], steps: int, block: int, device: torch.device,
                   timed_after: int = -1) -> tuple[dict[str, list[float]], dict[str, list[dict[str, float]]]]:
    """Step the trainers in alternate blocks of ``block`` steps (A, B, A, B ...) so that load from other processes
    hits them alike. Returns each one's step seconds (of the steps after ``timed_after``) and logged scalars."""
    seconds: dict[str, list[float]] = {n: [] for n in trainers}
    scalars: dict[str, list[dict[str, float]]] = {n: [] for n in trainers}
    for start in range(0, steps, block):
        for name, tr in trainers.items():
            for _ in range(min(block, steps - start)):
                t0 = time.perf_counter()
                out = tr.train_step()
                sync(device)
                if tr.step > timed_after:
                    seconds[name].append(time.perf_counter() - t0)
                tr.step += 1
                if out is not None:
                    scalars[name].append(out)
    return seconds, scalars


def per_method(args: argparse.Namespace, run_method: Callable[[str, argparse.Namespace, Path], dict],
               prefix: str) -> list[dict]:
    """``run_method(method, args, tmp)`` for each of ``args.methods``, their run folders in a temporary folder
    removed afterwards."""
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix=prefix))
    try:
        return [run_method(m, args, tmp) for m in args.methods]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def release(trainers: dict[str, Any]) -> None:
    """Release the run folders' locks (``Trainer.train`` would when it returns)."""
    for tr in trainers.values():
        if tr.lock is not None:
            tr.lock.release()


def write_json(path: Path | None, obj: Any) -> None:
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    print(f"\n# wrote {path}")
