"""Benchmark: building the Plenoptic frame cache (and the ISG / IST weights) with bounded memory.

Generates a synthetic multi-view video set (default 20 cameras x 300 frames at 256 x 192, H.264) plus a
``poses_bounds.npy``, then builds the uint8 frame cache twice, each time in a fresh subprocess so that peak RSS
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``) covers exactly one build:

1. cold: an empty cache root, every camera decoded into its memmap file;
2. warm: the same cache root, nothing decoded (the cache is reused).

The memory claim checked: peak RSS < 2 x (uint8 size of one camera's frames) + 1 GiB, i.e. memory grows with one
camera, not with the dataset (the whole set is 20 x that size). ``--weights`` also times the hierarchical
sampler's median / ISG / IST computation (cold and warm) and one 4096-ray batch.

Usage::

    python benchmarks/bench_video_cache.py                 # generate in /tmp/darenerf_bench_video, run, report
    python benchmarks/bench_video_cache.py --weights       # also the importance weights
    python benchmarks/bench_video_cache.py --cameras 4 --frames 60   # a quick smoke run
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def generate(root: Path, cameras: int, frames: int, width: int, height: int, seed: int = 0) -> None:
    """Write cam00.mp4 ... (libx264, yuv420p, 30 fps) and poses_bounds.npy (a planar forward-facing rig)."""
    import imageio.v3 as iio

    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    rows = []
    for c in range(cameras):
        path = root / f"cam{c:02d}.mp4"
        base = rng.integers(0, 256, (height // 8 + 1, width // 8 + 1, 3), dtype=np.uint8)
        texture = np.kron(base, np.ones((8, 8, 1), np.uint8))[:height, :width]  # 8 px blocks: compressible
        if not path.exists():
            clip = np.empty((frames, height, width, 3), np.uint8)
            for t in range(frames):
                img = np.roll(texture, shift=(c + t) % width, axis=1).astype(np.float32)
                cx, cy = width * (0.5 + 0.3 * np.sin(t / 20 + c)), height * (0.5 + 0.3 * np.cos(t / 15))
                blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * (height / 10) ** 2))
                clip[t] = np.clip(img * (1 - blob[..., None]) + 255 * blob[..., None], 0, 255).astype(np.uint8)
            iio.imwrite(path, clip, plugin="pyav", codec="libx264", fps=30)
            del clip
        x, z = (c % 5 - 2) * 0.1, (c // 5 - 2) * 0.1
        c2w = np.array([[1.0, 0, 0, x], [0, 1.0, 0, 0], [0, 0, 1.0, z]])
        mat = np.stack([-c2w[:, 1], c2w[:, 0], c2w[:, 2], c2w[:, 3], np.array([height, width, 0.9 * width])], 1)
        rows.append(np.concatenate([mat.reshape(-1), [2.0, 20.0]]))
    np.save(root / "poses_bounds.npy", np.array(rows))


def child(data: Path, cache: Path, weights: bool) -> None:
    """One build in this (fresh) process; prints a JSON line."""
    import resource

    import torch

    from darenerf_plugin.data_parsers.plenoptic import PlenopticDataParserConfig

    out: dict = {}
    t0 = time.perf_counter()
    parser = PlenopticDataParserConfig(data=data, cache_root=cache, max_frames=0).setup()
    train, test = parser.get_outputs("train"), parser.get_outputs("test")
    out["parse_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    train.images.load_all()
    test.images.load_all()
    out["frames_s"] = time.perf_counter() - t0
    out["frames_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    h, w = train.images.hw
    cams = len(train.images.cameras) + len(test.images.cameras)
    out.update(cameras=cams, frames=train.images.frames_per_camera, width=w, height=h,
               camera_bytes=train.images.frames_per_camera * h * w * 3)
    if weights:
        from darenerf_plugin.data.importance import HierarchicalSamplerConfig
        from darenerf_plugin.data.samplers import SamplerContext

        sampler = HierarchicalSamplerConfig().setup(data=train, context=SamplerContext(max_steps=100_000))
        t0 = time.perf_counter()
        sampler.prepare()
        out["weights_s"] = time.perf_counter() - t0
        out["weights_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        g = torch.Generator().manual_seed(0)
        times = []
        for step in (0, 30_000, 90_000) * 5:
            t0 = time.perf_counter()
            sampler.sample(4096, step, g)
            times.append(time.perf_counter() - t0)
        out["batch_ms"] = 1000 * float(np.median(times))
        # random batches map clean page-cache pages of the weight memmaps (kernel fault-around maps 64 KiB per
        # fault): they count in RSS but are file-backed and reclaimable; the anonymous part is what stays bounded
        out["after_batches_rss_mb"] = _status_kb("VmRSS") / 1024
        out["after_batches_anon_mb"] = _status_kb("RssAnon") / 1024
    print(json.dumps(out))


def _status_kb(field: str) -> int:
    """A field of /proc/self/status in KiB (Linux)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def run_child(data: Path, cache: Path, weights: bool) -> dict:
    cmd = [sys.executable, __file__, "--child", "--data", str(data), "--cache", str(cache)]
    cmd += ["--weights"] if weights else []
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="2"))
    if res.returncode != 0:
        raise SystemExit(f"child failed:\n{res.stderr}")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["process_s"] = time.perf_counter() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path("/tmp/darenerf_bench_video"), help="where the videos go")
    ap.add_argument("--cache", type=Path, default=None, help="cache root (default: <root>_cache, emptied first)")
    ap.add_argument("--cameras", type=int, default=20)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--weights", action="store_true", help="also build the ISG / IST weights and time a batch")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--data", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.data, args.cache, args.weights)
        return
    data = args.root / f"set_{args.cameras}x{args.frames}_{args.width}x{args.height}"
    t0 = time.perf_counter()
    generate(data, args.cameras, args.frames, args.width, args.height)
    gen_s = time.perf_counter() - t0
    cache = args.cache or args.root.with_name(args.root.name + "_cache")
    shutil.rmtree(cache, ignore_errors=True)
    cold = run_child(data, cache, args.weights)
    warm = run_child(data, cache, args.weights)
    one = cold["camera_bytes"]
    bound_mb = (2 * one + (1 << 30)) / (1 << 20)
    print(f"data: {cold['cameras']} cameras x {cold['frames']} frames at {cold['width']}x{cold['height']} "
          f"(generated/checked in {gen_s:.1f} s); one camera = {one / (1 << 20):.1f} MiB uint8, "
          f"all = {cold['cameras'] * one / (1 << 20):.0f} MiB")
    for name, r in (("cold (build)", cold), ("warm (cached)", warm)):
        line = (f"{name:14s} frames {r['frames_s']:6.2f} s  process {r['process_s']:6.2f} s  "
                f"peak RSS {r['frames_rss_mb']:7.1f} MiB")
        if args.weights:
            line += (f"  | weights {r['weights_s']:6.2f} s  peak RSS {r['weights_rss_mb']:7.1f} MiB  "
                     f"batch(4096) {r['batch_ms']:5.1f} ms (RSS after 15 batches {r['after_batches_rss_mb']:.0f} "
                     f"MiB, anonymous {r['after_batches_anon_mb']:.0f} MiB)")
        print(line)
    frames_peak = max(cold["frames_rss_mb"], warm["frames_rss_mb"])
    verdict = "OK" if frames_peak < bound_mb else "EXCEEDED"
    print(f"bound 2 x one camera + 1 GiB = {bound_mb:.0f} MiB: frame cache {verdict} (peak {frames_peak:.0f} MiB)", end="")
    if args.weights:
        w_peak = max(cold["weights_rss_mb"], warm["weights_rss_mb"])
        print(f"; weights {'OK' if w_peak < bound_mb else 'EXCEEDED'} (peak {w_peak:.0f} MiB)", end="")
    print()
    cache_mb = sum(p.stat().st_size for p in cache.rglob("*") if p.is_file()) / (1 << 20)
    print(f"cache on disk: {cache_mb:.0f} MiB in {cache}")


if __name__ == "__main__":
    main()
