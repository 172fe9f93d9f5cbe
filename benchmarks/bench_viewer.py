"""How much the web viewer slows training: wall time per training step with no viewer, with the viewer serving
but idle, and with the viewer rendering a camera that never rests (the worst case: something is always due).

The moving camera is driven in-process, as a browser dragging it would (ten camera updates a second), so the
figure is the viewer's own cost (rendering, JPEG encoding of every finished image, server threads) and not that of
a browser sharing the machine. Cases run round robin on fresh trainers with the same seed, so load from other
processes hits them alike; the step time is the mean interval between consecutive steps after ``--skip`` steps.

    python benchmarks/bench_viewer.py --method hexplane --steps 40 --repeats 3 --json bench_viewer.json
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
    if case != "off":
        tv = TrainingViewer(trainer, ViewerConfig(port=args.port))
        r = tv.viewer.renderer
        real_send = r.send

        def send(vid, img, job):  # encode as the server would for a browser (the probe view has no websocket)
            import imageio.v3 as iio

            iio.imwrite(io.BytesIO(), img, extension=".jpeg")
            real_send(vid, img, job)

        r.send = send
        if case == "render":
            cams = trainer.datamanager.train.cameras
            h, w = trainer.datamanager.train.images.hw
            base = np.eye(4)
            base[:3, :4] = cams.c2w[0].double().numpy()
            fov = 2 * np.arctan(0.5 * h / float(cams.fy[0]))

            def move() -> None:
                k = 0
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
    ap.add_argument("--cases", nargs="+", default=["off", "idle", "render"], choices=["off", "idle", "render"])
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
    for case in args.cases:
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
