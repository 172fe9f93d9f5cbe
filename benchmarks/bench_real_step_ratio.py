"""Step-time ratio of two methods in real training runs, measured side by side.

The throughput benchmark times steps of a dense workload (colour at every sample in the box); real runs skip empty
space with the occupancy grid, upsample, rebuild optimisers and decode the planes once per step, so the share of
the decode and the optimiser is larger there. This script trains both methods at the same time (one process each,
``--threads`` each, so both see the same machine load for the whole run), same preset, seed and step count, and
compares their training clocks (``wall_seconds`` in metrics.jsonl: training time only, evaluation excluded) at every
logged step both reached. The ratio per window of steps shows where the difference comes from (the grid size
grows at the upsamplings).

    python benchmarks/bench_real_step_ratio.py --data scenes/twister --methods darenerf hexplane \
        --max-steps 1200 --threads 1 --json outputs/real_step_ratio.json

Existing runs trained side by side can be compared without training: ``--runs RUN_A RUN_B``.

``--resumed RUN_A RUN_B --rounds N`` (``--profile K``: then K steps of each under torch.profiler, the ops side by
side) times the steps of two finished runs where they ended, at their final grid
and occupancy: both are resumed from their newest checkpoint (copies in a temporary folder; the runs are not
touched) in this one process, on ``--threads``, and their steps alternate (A, B, A, B ...) so that machine load hits
both alike; reported are the median step of each and the median of the per-round ratios. Seconds instead of the
tens of minutes of a side-by-side training, for the steps where the ratio is largest (the last window above):

    python benchmarks/bench_real_step_ratio.py --resumed RUN_DARENERF RUN_HEXPLANE --rounds 40 --threads 1
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchlib  # noqa: E402


def clock(run: Path) -> dict[int, float]:
    """Training seconds at each logged step of a run."""
    return benchlib.logged(run, "wall_seconds")


def mean_over(values: dict[int, float], lo: int, hi: int) -> float | None:
    """Mean of the values logged at steps in (lo, hi] (None when there are none)."""
    sel = [v for s, v in values.items() if lo < s <= hi]
    return sum(sel) / len(sel) if sel else None


def ratios(a: dict[int, float], b: dict[int, float], windows: int = 4,
           samples_a: dict[int, float] | None = None, samples_b: dict[int, float] | None = None) -> dict[str, Any]:
    """Cumulative ratio a/b at the last common step, and the ratio of the time spent in each of ``windows`` equal
    windows of the common steps (first window from the first common step, so start-up is left out). With the
    runs' logged samples per step (the samples the field evaluated, after empty-space skipping), each window also
    gets the ratio per sample: the step ratio divided by the ratio of samples, which leaves out how much empty
    space each run's occupancy grid skips."""
    steps = sorted(set(a) & set(b))
    if len(steps) < 2:
        raise ValueError("the runs share fewer than two logged steps")
    last = steps[-1]
    out: dict[str, Any] = {"last_step": last, "seconds_a": a[last], "seconds_b": b[last],
                           "ratio_total": a[last] / b[last], "windows": []}
    edges = [steps[round(i * (len(steps) - 1) / windows)] for i in range(windows + 1)]
    for lo, hi in zip(edges[:-1], edges[1:]):
        if hi <= lo:
            continue
        da, db = a[hi] - a[lo], b[hi] - b[lo]
        w: dict[str, Any] = {"steps": [lo, hi], "seconds_a": da, "seconds_b": db, "ratio": da / db}
        if samples_a is not None and samples_b is not None:
            sa, sb = mean_over(samples_a, lo, hi), mean_over(samples_b, lo, hi)
            if sa and sb:
                w.update(samples_a=sa, samples_b=sb, ratio_per_sample=(da / db) / (sa / sb))
        out["windows"].append(w)
    return out


def _train_command() -> str:
    """darenerf-train: on PATH, else beside this interpreter (a virtual environment that is not activated)."""
    import shutil

    found = shutil.which("darenerf-train")
    if found:
        return found
    beside = Path(sys.executable).parent / "darenerf-train"
    if beside.exists():
        return str(beside)
    raise SystemExit("darenerf-train is neither on PATH nor beside this Python: install the package first")


def train_side_by_side(args: argparse.Namespace, root: Path) -> list[Path]:
    """Start one darenerf-train per method at once and wait for all of them."""
    procs, runs = [], []
    for m in args.methods:
        out = root / m
        cmd = [_train_command(), m, "--data", str(args.data), "--preset", args.preset, "--threads", str(args.threads),
               "--seed", str(args.seed), "--output-dir", str(out), "--log-every", str(args.log_every),
               "--eval-images", "1"]
        if args.max_steps:
            cmd += ["--max-steps", str(args.max_steps)]
        log = open(root / f"{m}.log", "w")
        procs.append((m, subprocess.Popen(cmd + args.extra, stdout=log, stderr=subprocess.STDOUT), log))
        runs.append(out)
    for m, p, log in procs:
        rc = p.wait()
        log.close()
        if rc != 0:
            raise SystemExit(f"{m} exited with {rc}; see {root / (m + '.log')}")
    return runs


def resumed_rounds(runs: list[Path], rounds: int, warmup: int, threads: int, profile: int = 0) -> dict[str, Any]:
    """Steps of ``runs`` resumed where they ended, alternating, in this process (see the module docstring); with
    ``profile`` > 0, then that many more steps of each under torch.profiler, whose ops by self CPU time per step
    (ms) go to the result's ``profile``."""
    import shutil
    import statistics

    import torch

    torch.set_num_threads(threads)
    work = Path(tempfile.mkdtemp(prefix="resumed_step_ratio_"))
    trainers = []
    try:
        for i, run in enumerate(runs):
            trainers.append(benchlib.resumed_trainer(run, work / f"{i}-{run.name}", threads))
        start_steps = [t.step for t in trainers]
        times: list[list[float]] = [[] for _ in trainers]
        for r in range(warmup + rounds):
            for t, out in zip(trainers, times):
                start = time.perf_counter()
                t.train_step()
                t.step += 1
                if r >= warmup:
                    out.append(time.perf_counter() - start)
        per_round = [a / b for a, b in zip(times[0], times[1])]
        profiles = [_profile(t, profile) for t in trainers] if profile > 0 else []
        return {"profile": profiles, "steps_from": start_steps,
                "median_ms": [1e3 * statistics.median(x) for x in times],
                "ratio_of_medians": statistics.median(times[0]) / statistics.median(times[1]),
                "ratio_median_per_round": statistics.median(per_round),
                "ratio_per_round_quartiles": statistics.quantiles(per_round, n=4) if len(per_round) > 1 else [],
                "rounds": rounds, "warmup": warmup}
    finally:
        for t in trainers:
            if t.lock is not None:
                t.lock.release()
        shutil.rmtree(work, ignore_errors=True)


def _profile(trainer: Any, steps: int) -> dict[str, float]:
    """Self CPU milliseconds per step of each op over ``steps`` more steps of ``trainer``."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            trainer.train_step()
            trainer.step += 1
    rows = sorted(((e.key, e.self_cpu_time_total / 1e3 / steps) for e in prof.key_averages()), key=lambda r: -r[1])
    return dict(rows)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, help="scene folder (needed unless --runs)")
    ap.add_argument("--methods", nargs=2, default=["darenerf", "hexplane"], help="the two methods: ratio = first / second")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--max-steps", type=int, default=1200, help="steps per run (0 = the preset's)")
    ap.add_argument("--threads", type=int, default=1, help="threads per run (the two runs share the machine)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--log-every", type=int, default=50)
    ap.add_argument("--windows", type=int, default=4, help="equal windows of steps for the per-window ratios")
    ap.add_argument("--runs", nargs=2, type=Path, help="compare these two runs (trained side by side) instead")
    ap.add_argument("--resumed", nargs=2, type=Path, help="time these two finished runs' steps where they ended, "
                    "alternating in one process (see above) instead")
    ap.add_argument("--rounds", type=int, default=40, help="--resumed: timed rounds (one step of each run)")
    ap.add_argument("--warmup", type=int, default=3, help="--resumed: untimed rounds first")
    ap.add_argument("--profile", type=int, default=0, help="--resumed: then profile this many steps of each run "
                    "(torch.profiler; the ops with the most self CPU time per step, side by side)")
    ap.add_argument("--keep", type=Path, default=None, help="train into this folder and keep the runs")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("extra", nargs="*", help="after --: more darenerf-train flags for both runs")
    args = ap.parse_args(argv)
    load_before = os.getloadavg()
    start = time.time()
    if args.resumed:
        res = resumed_rounds(list(args.resumed), args.rounds, args.warmup, args.threads, args.profile)
        labels = [r.name for r in args.resumed]
        res.update(labels=labels, runs=[str(r) for r in args.resumed], load_before=load_before,
                   load_after=os.getloadavg(), seconds=time.time() - start, machine=benchlib.cpu_model(),
                   threads=args.threads)
        print(f"{labels[0]} / {labels[1]} resumed at steps {res['steps_from'][0]} / {res['steps_from'][1]}, "
              f"{args.rounds} rounds: median step {res['median_ms'][0]:.1f} / {res['median_ms'][1]:.1f} ms, "
              f"ratio {res['ratio_of_medians']:.3f} (median per round {res['ratio_median_per_round']:.3f})")
        if res["profile"]:
            a, b = res["profile"]
            top = sorted(set(list(a)[:15]) | set(list(b)[:15]), key=lambda k: -(a.get(k, 0) - b.get(k, 0)))
            print(benchlib.markdown_table(["op (self CPU)", f"{labels[0]} ms/step", f"{labels[1]} ms/step", "difference"],
                                          [[k, f"{a.get(k, 0):.1f}", f"{b.get(k, 0):.1f}",
                                            f"{a.get(k, 0) - b.get(k, 0):+.1f}"] for k in top]))
        benchlib.write_json(args.json, res)
        return res
    if args.runs:
        runs = list(args.runs)
        labels = [r.name for r in runs]
    else:
        if args.data is None:
            ap.error("--data is needed unless --runs is given")
        root = args.keep or Path(tempfile.mkdtemp(prefix="real_step_ratio_"))
        root.mkdir(parents=True, exist_ok=True)
        runs = train_side_by_side(args, root)
        labels = list(args.methods)
    res = ratios(clock(runs[0]), clock(runs[1]), args.windows,
                 benchlib.logged(runs[0], "samples"), benchlib.logged(runs[1], "samples"))
    res.update(labels=labels, runs=[str(r) for r in runs], load_before=load_before, load_after=os.getloadavg(),
               seconds=time.time() - start, machine=benchlib.cpu_model(), threads=args.threads)
    print(f"{labels[0]} / {labels[1]}: {res['ratio_total']:.3f} over steps to {res['last_step']} "
          f"({res['seconds_a']:.1f} s / {res['seconds_b']:.1f} s of training)")
    rows = [[f"{w['steps'][0]}-{w['steps'][1]}", f"{w['seconds_a']:.1f}", f"{w['seconds_b']:.1f}", f"{w['ratio']:.3f}",
             f"{w.get('samples_a', float('nan')) / 1e3:.0f} / {w.get('samples_b', float('nan')) / 1e3:.0f}",
             f"{w.get('ratio_per_sample', float('nan')):.3f}"] for w in res["windows"]]
    print(benchlib.markdown_table(["steps", f"{labels[0]} s", f"{labels[1]} s", "step ratio", "samples per step (k)",
                                   "ratio per sample"], rows))
    benchlib.write_json(args.json, res)
    return res


if __name__ == "__main__":
    main()
