"""The CPU heap setting (``--cpu-heap keep`` against ``system``): rendering and training speed, page faults, peak
memory, each mode in its own process (the setting is process-wide).

Rendering: the test images of a trained run, the two modes in alternate processes, ``--repeats`` rounds
(``keep, system, keep, system, ...``), so load from other processes hits them alike. Training: both modes trained
at the same time, one process each, from the same command (``--data``, ``--method``, ``--train-steps``, plus any
darenerf-train flags after ``--``), compared on their training clocks (metrics.jsonl ``wall_seconds``). Each
process's minor page faults, system time and peak resident memory come from the kernel (``os.wait4``).

    python benchmarks/bench_cpu_heap.py --run RUN --images 2 --repeats 3 --threads 1 \\
        --data DATA --method darenerf --train-steps 600 -- --preset quick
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

MODES = ("keep", "system")

RENDER_CHILD = """
import json, sys, time, torch
from darenerf_plugin.engine.evaluate import evenly_spaced
from darenerf_plugin.engine.loading import load_run
from darenerf_plugin.utils import heap
run, mode, images, threads = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
heap.configure(mode)
heap.configure = lambda _mode: ""  # load_run would apply the run's own setting; this process measures `mode`
torch.set_num_threads(threads)
loaded = load_run(run, device="cpu")
model, dm = loaded.pipeline.model, loaded.pipeline.datamanager
batches = [dm.eval_image(i)[0] for i in evenly_spaced(dm.num_eval_images(), images)]
with torch.no_grad():
    model.render(batches[0].slice(0, 1024))  # warm-up: kernels, decode cache
    t0 = time.perf_counter()
    for b in batches:
        model.render(b)
    dt = time.perf_counter() - t0
print(json.dumps({"rays": sum(len(b) for b in batches), "seconds": dt}))
"""


def _wait(proc: subprocess.Popen) -> dict:
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {"minor_faults": usage.ru_minflt, "system_s": usage.ru_stime, "user_s": usage.ru_utime,
            "max_rss_mb": usage.ru_maxrss / 1024}


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    """A child whose output goes to a file (pipes read after os.wait4 could fill and block it)."""
    with open(log, "w") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)


def _finish(proc: subprocess.Popen, log: Path, what: str) -> dict:
    usage = _wait(proc)
    if proc.returncode != 0:
        raise SystemExit(f"{what} failed:\n{log.read_text()[-4000:]}")
    return usage


def render_once(run: Path, mode: str, images: int, threads: int, tmp: Path) -> dict:
    log = tmp / f"render-{mode}.log"
    proc = _start([sys.executable, "-c", RENDER_CHILD, str(run), mode, str(images), str(threads)], log)
    res = _finish(proc, log, f"render child ({mode})")
    data = json.loads(log.read_text().strip().splitlines()[-1])
    res["rays_per_sec"] = data["rays"] / data["seconds"]
    return res


def train_pair(args: argparse.Namespace, extra: list[str], tmp: Path) -> dict[str, dict]:
    exe = str(Path(sys.executable).parent / "darenerf-train")
    procs = {}
    for mode in MODES:
        cmd = [exe, args.method, "--data", str(args.data), "--output-dir", str(tmp / mode), "--cpu-heap", mode,
               "--max-steps", str(args.train_steps), "--threads", str(args.threads), "--eval-images", "0",
               "--seed", str(args.seed), *extra]
        procs[mode] = _start(cmd, tmp / f"train-{mode}.log")
    res = {}
    for mode, proc in procs.items():
        usage = _finish(proc, tmp / f"train-{mode}.log", f"training ({mode})")
        rows = [json.loads(x) for x in (tmp / mode / "metrics.jsonl").read_text().splitlines() if x.strip()]
        last = [r for r in rows if "wall_seconds" in r and "loss" in r][-1]
        usage["train_seconds"] = last["wall_seconds"]
        usage["final_train_psnr"] = last.get("train_psnr")
        res[mode] = usage
    return res


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, default=None, help="trained run whose test images are rendered")
    ap.add_argument("--images", type=int, default=2, help="test images rendered per process")
    ap.add_argument("--repeats", type=int, default=3, help="rendering rounds (one process per mode per round)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of every process")
    ap.add_argument("--data", type=Path, default=None, help="scene to train on (both modes side by side)")
    ap.add_argument("--method", default="darenerf", help="method to train")
    ap.add_argument("--train-steps", type=int, default=0, help="training steps per mode (0: no training part)")
    ap.add_argument("--seed", type=int, default=42, help="training seed")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON here")
    args = ap.parse_args(argv)
    out: dict = {"load_average_at_start": [round(v, 2) for v in os.getloadavg()], "args": vars(args) | {"extra": extra}}
    rows = []
    tmp_dir = tempfile.TemporaryDirectory(prefix="bench_cpu_heap_")
    tmp = Path(tmp_dir.name)
    if args.run is not None:
        runs: dict[str, list[dict]] = {m: [] for m in MODES}
        for _ in range(args.repeats):
            for mode in MODES:
                runs[mode].append(render_once(args.run, mode, args.images, args.threads, tmp))
        out["render"] = runs
        med = {m: {k: statistics.median(r[k] for r in runs[m]) for k in runs[m][0]} for m in MODES}
        for m in MODES:
            rows.append([f"render {args.run.name}", m, f"{med[m]['rays_per_sec']:.0f} rays/s",
                         f"{med[m]['minor_faults']:.0f}", f"{med[m]['system_s']:.2f}", f"{med[m]['max_rss_mb']:.0f}"])
        out["render_speedup"] = med["keep"]["rays_per_sec"] / med["system"]["rays_per_sec"]
    if args.data is not None and args.train_steps > 0:
        t0 = time.perf_counter()
        pair = train_pair(args, extra, tmp)
        out["train"] = pair
        for m in MODES:
            rows.append([f"train {args.method} {args.data.name}, {args.train_steps} steps", m,
                         f"{pair[m]['train_seconds']:.1f} s", f"{pair[m]['minor_faults']:.0f}",
                         f"{pair[m]['system_s']:.2f}", f"{pair[m]['max_rss_mb']:.0f}"])
        out["train_speedup"] = pair["system"]["train_seconds"] / pair["keep"]["train_seconds"]
        out["train_wall_s"] = time.perf_counter() - t0
    print(f"\nload average at start {out['load_average_at_start']}, {args.threads} thread(s) per process")
    print(benchlib.markdown_table(["work", "cpu heap", "speed / time", "minor faults", "system s", "peak RSS MB"],
                                  rows))
    for k in ("render_speedup", "train_speedup"):
        if k in out:
            print(f"{k.replace('_', ' ')} (keep over system): {out[k]:.2f}x")
    benchlib.write_json(args.json, out)
    tmp_dir.cleanup()


if __name__ == "__main__":
    main()
