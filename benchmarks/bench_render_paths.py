"""Rendering speed of a trained run along the forward-only path, step by step: rays/s of its test images rendered
three ways, timed round robin (A, B, C, A, B, C ...) in one process so that load hits them alike:

* ``before``: what rendering did before the forward-only path: the plane-pair products through the autograd
  kernel (which also writes both factors and the corner indices and weights for a backward, then multiplies in a
  second pass), the planes' row tables stacked again in every call, the density evaluated at every sample, and
  the occupancy grid looked up in PyTorch. Emulated here by routing the forward-only kernel to the autograd
  kernel's forward, by giving each chunk its own state (``Model.render_state`` -> None) and by the PyTorch
  occupancy twin, with ``render_early_stop off``.
* ``forward-only``: the forward-only kernel and one state (with its tables) shared by all chunks; every sample.
* ``+ early stop``: also ``render_early_stop on`` (rays stop once their transmittance is below the colour
  threshold), with ``--segments`` valid samples per ray per density segment (the shipped ``EARLY_STOP_SEGMENT``
  by default).

The ``shipped`` column is the path the default ``render_early_stop auto`` takes for the run's rays: forward-only
where they have a background to composite, the early stop (with the first ``--segments`` value) where they have
none; the speed-up, density and ratio columns are those of that path.

It also prints the largest colour difference of each path from ``before`` (0 where there is no background) and
the share of density evaluations the early stop saves, and for scale the run's training rays/s (the median of its
logged ``rays_per_sec``, measured during training with its own threads and load).

    python benchmarks/bench_render_paths.py --run RUN [RUN ...] --images 2 --repeats 5 --threads 1 [--segments 32 16 64]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from pathlib import Path
from typing import Any, Iterator

import benchlib
from bench_occupancy_query import use_kernel, use_reference
from bench_render_chunk import logged_train_rays_per_sec

BASE_PATHS = ("before", "forward-only")


class _AutogradForward:
    """The compiled module with its forward-only pair kernel replaced by the autograd kernel's forward."""

    def __init__(self, real: Any):
        self._real = real

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)

    def plane_pair_sample_forward(self, *args: Any) -> Any:
        return self._real.plane_pair_sample(*args)[0]


def early_stop_path(segment: int) -> str:
    return f"+ early stop, G {segment}"


@contextlib.contextmanager
def render_path(model: Any, path: str) -> Iterator[None]:
    from darenerf_plugin.kernels import native, plane_sampling
    from darenerf_plugin.models import radiance

    early, load, segment = model.config.render_early_stop, plane_sampling.native, radiance.EARLY_STOP_SEGMENT
    if path == "before":
        real = native.load()

        class _Native:
            available = staticmethod(native.available)
            load = staticmethod(lambda: _AutogradForward(real))
            PlanePairSample = native.PlanePairSample
            PlaneSample = native.PlaneSample

        plane_sampling.native = _Native  # type: ignore[assignment]
        model.render_state = lambda: None
        use_reference(model)
    model.config.render_early_stop = "on" if path.startswith("+ early stop") else "off"
    if path.startswith("+ early stop"):
        radiance.EARLY_STOP_SEGMENT = int(path.rsplit(" ", 1)[1])
    try:
        yield
    finally:
        plane_sampling.native = load
        radiance.EARLY_STOP_SEGMENT = segment
        model.config.render_early_stop = early
        model.__dict__.pop("render_state", None)
        use_kernel(model)


def count_density(model: Any) -> dict[str, int]:
    """Wrap the field's density to count the points it is asked for."""
    field, inner = model.field, model.field.density
    counter = {"points": 0}

    def density(state: Any, x: Any, t: Any) -> Any:
        counter["points"] += int(x.shape[0])
        return inner(state, x, t)

    field.density = density
    return counter


def bench_run(run: Path, args: argparse.Namespace, paths: list[str]) -> dict:
    import torch

    loaded, model, batches = benchlib.load_test_batches(run, args.device, args.images)
    rays = sum(len(b) for b in batches)
    device = next(model.parameters()).device
    counter = count_density(model)
    seconds: dict[str, list[float]] = {p: [] for p in paths}
    images: dict[str, list[Any]] = {}
    points: dict[str, int] = {}
    with torch.no_grad():
        for rep in range(args.warmup + args.repeats):
            for p in paths:
                with render_path(model, p):
                    counter["points"] = 0
                    t0 = time.perf_counter()
                    outs = [model.render(b)["rgb"] for b in batches]
                    benchlib.sync(device)
                    dt = time.perf_counter() - t0
                images.setdefault(p, outs)
                points.setdefault(p, counter["points"])
                if rep >= args.warmup:
                    seconds[p].append(dt)
    rate = {p: rays / statistics.median(s) for p, s in seconds.items()}
    diff = {p: max(float((a - b).abs().max()) for a, b in zip(images[p], images["before"])) for p in paths}
    return {"run": str(run), "method": loaded.config.method_name, "rays": rays,
            "background": batches[0].background is not None, "render_rays_per_sec": rate, "seconds": seconds,
            "max_abs_rgb_diff_from_before": diff, "density_points": points,
            "train_rays_per_sec_logged": logged_train_rays_per_sec(run)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, nargs="+", required=True, help="trained run folders")
    ap.add_argument("--images", type=int, default=2, help="test images per run (evenly spaced)")
    ap.add_argument("--segments", type=int, nargs="+", default=None,
                    help="valid samples per ray per density segment of the early stop (default: the shipped one)")
    benchlib.add_common_args(ap, repeats=5)
    args = ap.parse_args()
    from darenerf_plugin.models.radiance import EARLY_STOP_SEGMENT

    paths = [*BASE_PATHS, *[early_stop_path(g) for g in (args.segments or [EARLY_STOP_SEGMENT])]]
    main_path = paths[2]
    device = benchlib.setup(args)
    info = benchlib.machine_info(device, args.threads)
    rows = [bench_run(r, args, paths) for r in args.run]
    print(f"\n{args.threads} threads, {device}; load average at start {info.get('load_average_at_start')}")
    head = ["run", "method", *[f"rays/s, {p}" for p in paths], "shipped", "speed-up", "density points saved",
            "max |rgb - before|", "training rays/s (logged)", "render / train"]
    table = []
    for r in rows:
        rate, pts = r["render_rays_per_sec"], r["density_points"]
        train = r["train_rays_per_sec_logged"]
        shipped = "forward-only" if r["background"] else main_path
        table.append([Path(r["run"]).name, r["method"], *[round(rate[p]) for p in paths], shipped,
                      f"{rate[shipped] / rate['before']:.2f}x", f"{1 - pts[shipped] / pts['before']:.0%}",
                      " / ".join(f"{r['max_abs_rgb_diff_from_before'][p]:.1e}" for p in paths[1:]),
                      round(train) if train else None,
                      f"{rate[shipped] / train:.2f}x" if train else None])
    print(benchlib.markdown_table(head, table))
    benchlib.write_json(args.json, {"machine": info, "args": {k: str(v) for k, v in vars(args).items()},
                                    "results": rows})


if __name__ == "__main__":
    main()
