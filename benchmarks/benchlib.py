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
from typing import Any, Callable, Iterator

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


def write_json(path: Path | None, obj: Any) -> None:
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    print(f"\n# wrote {path}")
