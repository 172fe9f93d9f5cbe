"""How much the web viewer slows training: wall time per training step with no viewer, with the viewer serving
but idle, and with the viewer rendering a camera that never rests (the worst case: something is always due).

``--cases paired`` measures the same on a loaded machine: one trainer with the viewer and the moving camera, the
viewer's hook switched on and off in alternate blocks of ``--block`` steps, so that drifting load from other
processes hits both alike; each block with the hook is compared with the mean of its two neighbours without it
(which cancels a drift of the step time as training goes on), blocks holding a schedule event (upsampling,
occupancy update) left out; the slowdown is (sum of the mean step wall times with the hook) / (the same without)
- 1, with the median of the per-block ratios beside it. It also splits the slowdown: the
hook's own wall time per step, and the steps' own compute (``trainer.train_seconds``) in the blocks with and
without the hook (a step made slower by rendering before it, through caches or the allocator, shows there), and
reports the render share, render seconds / training seconds.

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
    mover, stop = None, threading.Event()
    compute: list[float] = []  # trainer.train_seconds after each step (paired case)
    hook_seconds: list[float] = []  # wall time of each call of the viewer's hook (paired case)
    # one viewer per case (a second one would chain its hook onto the first and serve on its own port)
    tv = None if case == "off" else TrainingViewer(trainer, ViewerConfig(port=args.port))
    if case == "paired":
        assert tv is not None
        viewer_hook = tv.on_step

        def alternate(t, step):  # the viewer's hook in odd blocks only (the render work waits meanwhile)
            stamps.append(time.perf_counter())
            compute.append(t.train_seconds)  # the steps' own time: tells a slower step from the hook's time
            if (step // args.block) % 2 == 1:
                h0 = time.perf_counter()
                viewer_hook(t, step)
                hook_seconds.append(time.perf_counter() - h0)
            else:
                tv._seen_seconds = t.train_seconds  # no allowance earned while the hook is off

        tv._chained = None  # the stamps are taken by `alternate`, in both kinds of block
        trainer.on_step = alternate
    if tv is not None:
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
        # a block holding a schedule event (upsampling, occupancy update: a step several times the others) says
        # nothing about the viewer (the gap of step s holds the event of step s - 1 or s)
        events = {s for e in schedule_events(cfg) for s in (e, e + 1)}
        event_blocks = {int(b) for s, b in zip(steps.tolist(), blocks.tolist()) if s in events}
        ratios, slowdown = block_slowdown(gaps, blocks, on, args.block, event_blocks)
        res.update(pair_ratios=ratios, pairs_left_out=len(event_blocks), slowdown=slowdown,
                   slowdown_median_of_pairs=float(np.median(ratios)) - 1 if ratios else None)
        res["step_seconds_on"], res["step_seconds_off"] = float(gaps[on].mean()), float(gaps[~on].mean())
        # the slowdown split in two: the hook's own time, and the steps' own compute getting slower beside it
        dc = np.diff(np.asarray(compute[args.skip:]))
        res["compute_seconds_on"], res["compute_seconds_off"] = float(dc[on].mean()), float(dc[~on].mean())
        res["hook_seconds_per_step"] = float(np.mean(hook_seconds)) if hook_seconds else 0.0
        res["gaps"], res["compute"], res["hook_on"] = gaps.tolist(), dc.tolist(), on.tolist()  # per step, to inspect
    if tv is not None:
        r = tv.viewer.renderer
        res.update(render_seconds=r.render_seconds, images=r.images_sent, render_rays_per_sec=r.speed.rays_per_sec)
    return res


def block_slowdown(gaps: np.ndarray, blocks: np.ndarray, on: np.ndarray, block: int,
                   left_out: set[int]) -> tuple[list[float], float | None]:
    """Per-block ratios and the slowdown of alternating blocks of steps with (``on``) and without the hook.

    Each complete block with the hook is compared with the mean of the complete blocks without it on both sides
    (A B A): the step time drifts as training goes on (here it falls as empty space is learnt), which a comparison
    with the block before only would count as the viewer's effect; a linear drift cancels. Blocks in
    ``left_out`` (schedule events) and their triples are skipped. The slowdown is (sum of the hook blocks' mean
    step times) / (sum of their neighbours' means) - 1, None when no triple is complete.
    """
    ratios, on_sum, off_sum = [], 0.0, 0.0
    for b in sorted(set(blocks[on].tolist())):
        a, c, d = gaps[blocks == b - 1], gaps[blocks == b], gaps[blocks == b + 1]
        if {b - 1, b, b + 1} & left_out or not (len(a) == len(c) == len(d) == block):
            continue
        off = 0.5 * (float(a.mean()) + float(d.mean()))
        ratios.append(float(c.mean()) / off)
        on_sum, off_sum = on_sum + float(c.mean()), off_sum + off
    return ratios, (on_sum / off_sum - 1 if ratios else None)


def schedule_events(cfg) -> list[int]:
    """Steps at which the run does more than a step: upsampling and occupancy updates."""
    model = cfg.model
    grid, occ = getattr(model, "grid", None), getattr(model, "occupancy", None)
    return sorted({*(getattr(grid, "upsample_steps", ()) or ()), *(getattr(occ, "update_steps", ()) or ())})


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
                print(f"# repeat {rep} {case}: " + str({k: v for k, v in res.items() if not isinstance(v, list)}), flush=True)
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
            ["paired", "ms / step, viewer off", "ms / step, rendering", "slowdown % (paired blocks)", "median of pair ratios %",
             "render s / train s %", "step compute ms off / on", "hook ms / step"],
            [[f"repeat {i}", s["step_seconds_off"] * 1000, s["step_seconds_on"] * 1000,
              None if s["slowdown"] is None else 100 * s["slowdown"],
              None if s["slowdown_median_of_pairs"] is None else 100 * s["slowdown_median_of_pairs"], 100 * sh,
              f"{s['compute_seconds_off'] * 1000:.1f} / {s['compute_seconds_on'] * 1000:.1f}",
              s["hook_seconds_per_step"] * 1000] for i, (s, sh) in enumerate(zip(ps, share))]))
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
