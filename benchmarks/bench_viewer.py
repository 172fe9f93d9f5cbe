"""How much the web viewer slows training: wall time per training step with no viewer, with the viewer serving
but idle, and with the viewer rendering a camera that never rests (the worst case: something is always due).

``--cases paired`` measures the same on a loaded machine: one trainer with the viewer and the moving camera, the
viewer's hook switched on and off in alternate blocks of ``--block`` steps, so that drifting load from other
processes hits both alike; the slowdown is the median over block pairs of (step time with rendering) / (step
time without) - 1. It also reports the hook's own share, render seconds / training seconds.

The moving camera is driven in-process, as a browser dragging it would (ten camera updates a second), so the
figure is the viewer's own cost (rendering, JPEG encoding of every finished image, server threads) and not that of
a browser sharing the machine. Cases run round robin on fresh trainers with the same seed, so load from other
processes hits them alike; the step time is the mean interval between consecutive steps after ``--skip`` steps.

    python benchmarks/bench_viewer.py --method hexplane --steps 40 --repeats 3 --json bench_viewer.json
    python benchmarks/bench_viewer.py --cases paired --steps 64 --block 4 --repeats 2 --camera moving|resting
"""

from __future__ import annotations

import argparse
import io
import shutil
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import benchlib

REPO = Path(__file__).resolve().parents[1]


def run_case(case: str, args: argparse.Namespace, out: Path) -> dict:
    from darenerf_plugin.cli.train import build_config
    from darenerf_plugin.engine.trainer import Trainer
    from darenerf_plugin.viewer.render_job import ViewRequest
    from darenerf_plugin.viewer.server import ViewerConfig
    from darenerf_plugin.viewer.training import TrainingViewer

    shutil.rmtree(out, ignore_errors=True)
    cfg = build_config(args.method, ["--data", str(args.data), "--output-dir", str(out), "--max-steps",
                                     str(args.steps), "--threads", str(args.threads), "--device", args.device,
                                     "--eval-images", "1", "--checkpoint-every", str(10**9)])
    stamps: list[float] = []
    trainer = Trainer(cfg, quiet=True, on_step=lambda t, s: stamps.append(time.perf_counter()))
    tv, mover, stop = None, None, threading.Event()
    if case == "paired":
        tv = TrainingViewer(trainer, ViewerConfig(port=args.port))
        hook = trainer.on_step

        def alternate(t, step):  # the viewer's hook in odd blocks only (the render work waits meanwhile)
            stamps.append(time.perf_counter())
            if (step // args.block) % 2 == 1:
                hook(t, step)
            else:
                tv._seen_seconds = t.train_seconds  # no allowance earned while the hook is off

        tv._chained = None
        trainer.on_step = alternate
    if case != "off":
        if tv is None:
            tv = TrainingViewer(trainer, ViewerConfig(port=args.port))
        tv = TrainingViewer(trainer, ViewerConfig(port=args.port))
        r = tv.viewer.renderer
        real_send = r.send

        def send(vid, img, job):  # encode as the server would for a browser (the probe view has no websocket)
            import imageio.v3 as iio

            iio.imwrite(io.BytesIO(), img, extension=".jpeg")
            real_send(vid, img, job)

        r.send = send
        if case in ("render", "paired"):
            cams = trainer.datamanager.train.cameras
            h, w = trainer.datamanager.train.images.hw
            base = np.eye(4)
            base[:3, :4] = cams.c2w[0].double().numpy()
            fov = 2 * np.arctan(0.5 * h / float(cams.fy[0]))

            def move() -> None:
                k = 0
                if args.camera == "resting":  # one view: full images, re-rendered as training moves on
                    r.set_view("probe", ViewRequest(base, fov, args.aspect, 0.5), canvas=args.canvas)
                    return
                while not stop.is_set():
                    k += 1
                    c2w = base.copy()
                    c2w[:3, 3] += 0.02 * np.sin(0.3 * k)  # a small orbit jitter: a new view every update
                    r.set_view("probe", ViewRequest(c2w, fov, args.aspect, (k % 50) / 49), canvas=args.canvas)
                    time.sleep(0.1)

            mover = threading.Thread(target=move, daemon=True)
            mover.start()
    try:
        trainer.train()
    finally:
        stop.set()
        if mover is not None:
            mover.join(2)
        if tv is not None:
            tv.close()
    gaps = np.diff(stamps[args.skip:])
    res = {"case": case, "step_seconds": float(gaps.mean()), "train_seconds_per_step": trainer.train_seconds / args.steps}
    if case == "paired":
        # gap k is the wall time of step skip + k + 2 plus the hook after step skip + k + 1
        steps = np.arange(args.skip + 1, args.skip + 1 + len(gaps))
        on = (steps // args.block) % 2 == 1
        blocks = steps // args.block
        pairs = []
        for b in sorted(set(blocks[on].tolist())):
            a, c = gaps[blocks == b - 1], gaps[blocks == b]
            if len(a) and len(c) and not on[blocks == b - 1].any():
                pairs.append(float(c.mean() / a.mean()))
        res.update(pair_ratios=pairs, slowdown=float(np.median(pairs)) - 1 if pairs else None)
        res["step_seconds_on"], res["step_seconds_off"] = float(gaps[on].mean()), float(gaps[~on].mean())
    if tv is not None:
        r = tv.viewer.renderer
        res.update(render_seconds=r.render_seconds, images=r.images_sent, render_rays_per_sec=r.speed.rays_per_sec)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=REPO / "scenes" / "twister", help="dataset folder")
    ap.add_argument("--method", default="hexplane", help="registered method (quick preset)")
    ap.add_argument("--steps", type=int, default=40, help="training steps per case")
    ap.add_argument("--skip", type=int, default=5, help="first steps left out of the mean (warm-up)")
    ap.add_argument("--port", type=int, default=7391, help="viewer port (loopback)")
    ap.add_argument("--aspect", type=float, default=16 / 9, help="aspect of the simulated browser canvas")
    ap.add_argument("--canvas", type=int, nargs=2, default=(720, 1280), help="canvas height width")
    ap.add_argument("--cases", nargs="+", default=["off", "idle", "render"],
                    choices=["off", "idle", "render", "paired"])
    ap.add_argument("--camera", default="moving", choices=["moving", "resting"],
                    help="moving: a new view ten times a second (coarse images); resting: one view (full images)")
    ap.add_argument("--block", type=int, default=4, help="steps per block with --cases paired")
    benchlib.add_common_args(ap, repeats=3)
    args = ap.parse_args()
    args.canvas = tuple(args.canvas)
    device = benchlib.setup(args)
    info = benchlib.machine_info(device, args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="bench_viewer_"))
    samples: dict[str, list[dict]] = {c: [] for c in args.cases}
    try:
        for rep in range(args.warmup + args.repeats):
            for case in args.cases:
                res = run_case(case, args, tmp / case)
                print(f"# repeat {rep} {case}: {res}", flush=True)
                if rep >= args.warmup:
                    samples[case].append(res)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    base = statistics.median(s["step_seconds"] for s in samples["off"]) if "off" in samples else None
    rows = []
    if "paired" in samples:
        ps = samples["paired"]
        share = [s["render_seconds"] / (s["train_seconds_per_step"] * args.steps) for s in ps]
        print(benchlib.markdown_table(
            ["paired", "ms / step, viewer off", "ms / step, rendering", "slowdown % (median of block pairs)",
             "render s / train s %"],
            [[f"repeat {i}", s["step_seconds_off"] * 1000, s["step_seconds_on"] * 1000,
              None if s["slowdown"] is None else 100 * s["slowdown"], 100 * sh] for i, (s, sh) in
             enumerate(zip(ps, share))]))
    for case in [c for c in args.cases if c != "paired"]:
        step = statistics.median(s["step_seconds"] for s in samples[case])
        rend = [s.get("render_seconds", 0.0) for s in samples[case]]
        rows.append([case, step * 1000, None if base is None else 100 * (step / base - 1),
                     statistics.median(rend), statistics.median(s.get("images", 0) for s in samples[case])])
    print(f"\n{args.method} on {args.data.name}, {args.steps} steps, {args.threads} threads, {device}; "
          f"load average at start {info.get('load_average_at_start')}")
    print(benchlib.markdown_table(["case", "ms / step (median)", "slowdown %", "render s / run", "images / run"],
                                  rows))
    benchlib.write_json(args.json, {"machine": info, "args": {k: str(v) for k, v in vars(args).items()},
                                    "samples": samples})


if __name__ == "__main__":
    main()
