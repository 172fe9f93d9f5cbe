"""Benchmark: the ISG / IST importance-weight precompute of the hierarchical sampler, on synthetic stand-ins of a
multi-view video, and its fitted scaling to the full Plenoptic size.

Each case writes one camera's frame cache (T frames of H x W, smooth random content with a moving square and
per-frame brightness jitter, so ISG and IST have real work) and times what the sampler's ``prepare`` does at the
default settings: the temporal median, ISG (gamma 0.02: stages 1 and 2 share one table) and IST (alpha 0.2,
+-25 frames), each written as row running sums to the cache. Wall and CPU seconds per case; a least-squares fit
``seconds = a * megapixel_frames`` over the cases extrapolates to ``--target-cameras`` x ``--target-frames`` at
``--target-size`` (default 20 x 300 at 1352x1014, the Plenoptic videos at their 2x-down training size), the bytes
written too. ``--numpy`` times the NumPy twins instead of the compiled kernels.

Usage::

    python benchmarks/bench_importance.py --threads 2 --json bench_importance.json
    python benchmarks/bench_importance.py --sizes 300x127x169 300x254x338 --threads 2
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import benchlib


def stand_in(t: int, h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:h, 0:w]
    base = np.stack([127 + 100 * np.sin(xs / 17 + c) * np.cos(ys / 23 - c) for c in range(3)], -1)
    frames = np.empty((t, h, w, 3), np.uint8)
    side = max(2, min(h, w) // 5)
    for k in range(t):
        f = base + rng.normal(0, 3, (1, 1, 3))
        y0 = int((h - side) * (0.5 + 0.5 * np.sin(k / 20)))
        x0 = int((w - side) * (0.5 + 0.5 * np.cos(k / 31)))
        f[y0:y0 + side, x0:x0 + side] = 255 - f[y0:y0 + side, x0:x0 + side]
        frames[k] = np.clip(f, 0, 255).astype(np.uint8)
    return frames


def one_case(t: int, h: int, w: int, root: Path) -> dict:
    import darenerf_plugin.data.importance as imp
    from darenerf_plugin.data.video_cache import CameraFrames, VideoInfo, write_npy_stream

    src = root / "cam00.mp4"
    src.write_bytes(b"stand-in")
    cam = CameraFrames(VideoInfo(src, t, w, h), 0, t, 1, root / "cache")
    write_npy_stream(cam.path, cam.shape, np.uint8, (stand_in(min(32, t - s), h, w, seed=s)
                                                      for s in range(0, t, 32)))
    cfg = imp.HierarchicalSamplerConfig()
    budget = cfg.chunk_megabytes << 20
    w0, c0 = time.perf_counter(), time.process_time()
    imp.build_table([cam], "isg", {"gamma": cfg.isg_gamma_stage2}, cfg.weight_block, budget)
    w1, c1 = time.perf_counter(), time.process_time()
    imp.build_table([cam], "ist", {"alpha": cfg.ist_alpha, "shift": cfg.ist_shift}, cfg.weight_block, budget)
    w2, c2 = time.perf_counter(), time.process_time()
    written = sum(p.stat().st_size for p in (root / "cache" / "derived").glob("*.npy"))
    shutil.rmtree(root / "cache" / "derived")
    return {"frames": t, "height": h, "width": w, "mpx_frames": t * h * w / 1e6,
            "isg_wall_s": w1 - w0, "ist_wall_s": w2 - w1, "wall_s": w2 - w0, "cpu_s": c2 - c0,
            "bytes_written": written}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["300x127x169", "300x254x338"],
                    help="cases as FRAMESxHEIGHTxWIDTH (one camera each)")
    ap.add_argument("--target-cameras", type=int, default=20)
    ap.add_argument("--target-frames", type=int, default=300)
    ap.add_argument("--target-size", default="1014x1352", help="HEIGHTxWIDTH of the extrapolation")
    ap.add_argument("--numpy", action="store_true", help="time the NumPy twins (no compiled kernels)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    if a.numpy:
        os.environ["DARENERF_NATIVE"] = "0"
    else:
        from darenerf_plugin.kernels import native

        if native.load() is None:
            raise SystemExit("the compiled kernels are unavailable; use --numpy")
    rows = []
    for spec in a.sizes:
        t, h, w = (int(v) for v in spec.split("x"))
        with tempfile.TemporaryDirectory() as tmp:
            r = one_case(t, h, w, Path(tmp))
        rows.append(r)
        print(f"  {t} frames {w}x{h}: ISG {r['isg_wall_s']:.1f} s, IST {r['ist_wall_s']:.1f} s, wall {r['wall_s']:.1f} s "
              f"({r['wall_s'] / r['mpx_frames'] * 1e3:.1f} ms / Mpx-frame), CPU {r['cpu_s']:.1f} s, "
              f"{r['bytes_written'] / 2**20:.0f} MiB written", flush=True)
    x = np.array([r["mpx_frames"] for r in rows])
    fit = {k: float((x @ np.array([r[k] for r in rows])) / (x @ x)) for k in ("wall_s", "cpu_s", "bytes_written")}
    th, tw = (int(v) for v in a.target_size.split("x"))
    target = a.target_cameras * a.target_frames * th * tw / 1e6
    est = {k: v * target for k, v in fit.items()}
    print(f"fit over {len(rows)} case(s): {fit['wall_s'] * 1e3:.1f} ms wall, {fit['cpu_s'] * 1e3:.1f} ms CPU per "
          f"Mpx-frame -> {a.target_cameras} cameras x {a.target_frames} frames at {tw}x{th} ({target:.0f} Mpx-frames): "
          f"{est['wall_s'] / 60:.1f} min wall, {est['cpu_s'] / 60:.1f} min CPU"
          + ("" if a.numpy else f" (the kernels split rows over threads: {est['cpu_s'] / 60 / a.threads:.1f} min on "
                                f"{a.threads} free cores)")
          + f", {est['bytes_written'] / 2**30:.1f} GiB written")
    benchlib.write_json(a.json, {"machine": benchlib.machine_info(torch.device("cpu"), a.threads),
                                 "kernels": "numpy" if a.numpy else "native", "cases": rows, "per_mpx_frame": fit,
                                 "target_mpx_frames": target, "estimate": est})


if __name__ == "__main__":
    main()
