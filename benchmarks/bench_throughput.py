"""Benchmark: training and rendering throughput per method, step-time breakdown, DaReNeRF / baseline ratio,
scaling with batch size, plane resolution and frames, and peak memory.

Every model is built directly at a fixed resolution (``--grid`` voxels per axis, ``--time-grid`` time samples;
no upsampling, no occupancy grid), so a step at the upstream resolutions (HexPlane D-NeRF 200^3, TensoRF lego
300^3) can be timed without training through the coarse-to-fine schedule. All methods get the same batch, grid,
samples per ray and seed, and their steps are timed round robin (method A, B, C, A, B, C ...) so that load from
other processes hits them alike; the ratio DaReNeRF / baseline comes from that same run.

Workload: ``--workload dense`` (default) evaluates colour at every sample inside the box (weight threshold 0),
the same work for every method whatever its random initial density; ``--workload configured`` keeps the method's
threshold (then colour work depends on the initial density and differs between methods).

Sections (``--sections``):

* ``throughput``: train step time -> rays/s and samples/s; render rays/s with cached planes (eval mode, no grad,
  planes decoded once) and the decode time that a cache miss adds; peak memory during the steps (process RSS on
  CPU -- the whole process, so it includes the other models alive at that moment --, max_memory_allocated on
  CUDA); the step-time ratio of each DaRe method to the baseline with equal plane shapes.
* ``breakdown``: torch.profiler over ``--repeats`` steps with record_function ranges (data, decode, ray sampling,
  plane sampling, MLP, volume rendering, losses, backward, finite-gradient check, optimiser). The ranges are
  added by wrapping the core functions here, for the duration of the profile only (no core code changes, zero
  cost otherwise); backward is split by autograd node (DTCWT, plane sampling, rest).
* ``scaling``: step time against batch size, plane resolution (at fixed samples per ray), grid resolution
  (samples follow the grid rule) and time resolution ("frames" of the spatio-temporal planes), one factor at a
  time from the base config; the log-log slope per factor (1 = linear).

``--upstream`` measures throughput at the upstream-comparable configuration instead: batch 4096 and 1024, grid
200^3 with 24 time samples for a dynamic scene (HexPlane dnerf_slim), 300^3 for a static one (TensoRF lego).
That is minutes per step on 2 CPU cores; use --repeats 2 --warmup 1.

Usage::

    python benchmarks/bench_throughput.py --threads 2 --repeats 5 --json bench_throughput.json
    python benchmarks/bench_throughput.py --upstream --repeats 2 --json bench_upstream.json
    python benchmarks/bench_throughput.py --grid 16 --time-grid 4 --batch 64 --repeats 2 \\
        --scale-batch 32 64 --scale-planes 16 24 --scale-frames 4 8      # seconds-long smoke run
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

import torch

import benchlib
from darenerf_plugin.utils.sizes import parameter_bytes

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO / "scenes" / "twister"


# ------------------------------------------------------------------------------------------------------ building
@dataclasses.dataclass(frozen=True)
class Case:
    """One fixed-resolution training configuration."""

    grid: int
    time_grid: int
    batch: int
    samples: int | None  # cap on samples per ray (None = the grid rule)

    def label(self) -> str:
        s = f"grid {self.grid}^3" + (f", T {self.time_grid}" if self.time_grid > 1 else "") + f", batch {self.batch}"
        return s + (f", <= {self.samples} samples/ray" if self.samples else "")


_RUNS = [0]


def build_trainer(method: str, data: Path, case: Case, args: argparse.Namespace, tmp: Path) -> Any:
    from darenerf_plugin.launch import build_config
    from darenerf_plugin.engine.trainer import Trainer

    cfg = build_config(method, ["--data", str(data), "--preset", "quick", *args.train_args])
    m = cfg.model
    m.grid = dataclasses.replace(m.grid, init_voxels=case.grid ** 3, final_voxels=case.grid ** 3, upsample_steps=(),
                                 time_init=case.time_grid, time_final=case.time_grid)
    m.occupancy = dataclasses.replace(m.occupancy, update_steps=())
    if case.samples:
        m.max_samples = case.samples
    if args.workload == "dense":
        m.weight_threshold = 0.0
    cfg.datamanager.batch_size = case.batch
    cfg.max_steps = 10 ** 9
    cfg.log_every = 10 ** 9
    cfg.checkpoint_every = 10 ** 9
    cfg.seed = args.seed
    cfg.device = args.device
    cfg.threads = args.threads
    _RUNS[0] += 1
    cfg.output_dir = tmp / f"{_RUNS[0]:03d}-{method}-{case.grid}-{case.time_grid}-{case.batch}-{case.samples}"
    return Trainer(cfg, quiet=True)


def step_fn(tr: Any) -> Callable[[], dict[str, float] | None]:
    def step() -> dict[str, float] | None:
        out = tr.train_step()
        tr.step += 1
        return out

    return step


def plane_shapes(tr: Any) -> list[tuple[int, ...]]:
    with torch.no_grad():
        return [tuple(p.shape) for p in tr.model.field.planes.planes()]


def baseline_pairs(methods: list[str], scene: Any) -> list[tuple[str, str]]:
    from darenerf_plugin.report.modes import baseline_for

    pairs = []
    for m in methods:
        b = baseline_for(m, scene)
        if b is not None and b in methods:
            pairs.append((m, b))
    return pairs


# ------------------------------------------------------------------------------------------------------ throughput
def run_throughput(methods: list[str], data: Path, case: Case, args: argparse.Namespace, tmp: Path,
                   device: torch.device, scene: Any) -> dict[str, Any]:
    trainers = {m: build_trainer(m, data, case, args, tmp) for m in methods}
    steps = {m: step_fn(tr) for m, tr in trainers.items()}
    samples: dict[str, list[float]] = {m: [] for m in methods}
    times: dict[str, list[float]] = {m: [] for m in methods}
    peaks = {m: benchlib.PeakMemory(device) for m in methods}
    for _ in range(args.warmup):
        for m in methods:
            steps[m]()
    for _ in range(args.repeats):  # round robin
        for m in methods:
            holder: dict[str, Any] = {}
            with peaks[m].measure():
                times[m].append(benchlib.timed(lambda: holder.setdefault("out", steps[m]()), device))
            out = holder.get("out")
            if out is not None:
                samples[m].append(out["samples"])
    # rendering with cached planes
    render: dict[str, list[float]] = {m: [] for m in methods}
    decode: dict[str, list[float]] = {m: [] for m in methods}
    rays = {}
    for m, tr in trainers.items():
        tr.model.eval()
        batch, _ = tr.datamanager.eval_image(0)
        rays[m] = batch
        with torch.no_grad():
            tr.model.render(batch, chunk=args.render_chunk)  # warm: decodes and caches the planes
    for _ in range(args.repeats):
        for m, tr in trainers.items():
            with torch.no_grad():
                render[m].append(benchlib.timed(lambda: tr.model.render(rays[m], chunk=args.render_chunk), device))
                decode[m].append(benchlib.timed(lambda: tr.model.field.planes.decode(), device))
    rows = {}
    for m, tr in trainers.items():
        st = benchlib.stats(times[m])
        rs = benchlib.stats(render[m])
        ds = benchlib.stats(decode[m])
        n_rays = len(rays[m])
        spr = statistics.mean(samples[m]) / case.batch if samples[m] else None
        rows[m] = {
            "step": st, "train_rays_per_s": case.batch / st["median"],
            "train_samples_per_s": (statistics.mean(samples[m]) / st["median"]) if samples[m] else None,
            "samples_per_ray": spr, "render": rs, "render_rays": n_rays,
            "render_rays_per_s_cached": n_rays / rs["median"],
            "decode": ds, "render_rays_per_s_uncached": n_rays / (rs["median"] + ds["median"]),
            "peak_memory_bytes": peaks[m].peak, "memory_before_bytes": peaks[m].start,
            "model_bytes": parameter_bytes(tr.model), "plane_shapes": plane_shapes(tr),
        }
    ratios = []
    for dare, base in baseline_pairs(methods, scene):
        per_round = [a / b for a, b in zip(times[dare], times[base])]
        ratios.append({"method": dare, "baseline": base,
                       "equal_plane_shapes": rows[dare]["plane_shapes"] == rows[base]["plane_shapes"],
                       "step_ratio_of_medians": rows[dare]["step"]["median"] / rows[base]["step"]["median"],
                       "step_ratio_median_per_round": statistics.median(per_round),
                       "render_ratio_cached": rows[dare]["render"]["median"] / rows[base]["render"]["median"]})
    for tr in trainers.values():
        tr.logger.close()
    return {"case": dataclasses.asdict(case), "label": case.label(), "methods": rows, "ratios": ratios,
            "memory_kind": "cuda max_memory_allocated" if device.type == "cuda" else "process RSS"}


def print_throughput(res: dict[str, Any]) -> None:
    print(f"\n## Throughput ({res['label']}; peak memory = {res['memory_kind']})\n")
    rows = []
    for m, r in res["methods"].items():
        rows.append([m, 1e3 * r["step"]["median"], 1e3 * r["step"]["min"], r["train_rays_per_s"],
                     r["train_samples_per_s"], r["samples_per_ray"], r["render_rays_per_s_cached"],
                     1e3 * r["decode"]["median"], r["render_rays_per_s_uncached"], r["model_bytes"] / 1e6,
                     r["peak_memory_bytes"] / 2 ** 20])
    print(benchlib.markdown_table(["method", "step ms (median)", "step ms (min)", "train rays/s", "train samples/s",
                                   "samples/ray", "render rays/s (cached planes)", "decode ms",
                                   "render rays/s (decode each call)", "params MB", "peak MiB"], rows))
    if res["ratios"]:
        print()
        print(benchlib.markdown_table(
            ["method / baseline", "equal plane shapes", "step ratio (medians)", "step ratio (median per round)",
             "render ratio (cached)"],
            [[f"{r['method']} / {r['baseline']}", r["equal_plane_shapes"], r["step_ratio_of_medians"],
              r["step_ratio_median_per_round"], r["render_ratio_cached"]] for r in res["ratios"]]))


# ------------------------------------------------------------------------------------------------------ breakdown
_TOP = ["data", "forward", "losses", "backward", "finite check", "optimizer"]
_FORWARD = ["decode", "ray sampling", "plane sampling", "mlp", "volume rendering"]
_OPT_KEYS = ("Optimizer.step#Adam.step", "Optimizer.zero_grad#Adam.zero_grad")


def _wrap(fn: Callable, label: str) -> Callable:
    def wrapped(*a: Any, **k: Any) -> Any:
        with torch.profiler.record_function(label):
            return fn(*a, **k)

    wrapped.__wrapped__ = fn  # type: ignore[attr-defined]
    return wrapped


# (module, class or None, attribute, label): the functions of the step, as the core names them today. A rename
# in the core makes this fail loudly (AttributeError) rather than measure nothing.
PATCHES = [
    ("darenerf_plugin.data.datamanager", "DataManager", "next_batch", "data"),
    ("darenerf_plugin.models.radiance", "RadianceModel", "forward", "forward"),
    ("darenerf_plugin.fields.plane_field", "PlaneField", "prepare", "decode"),
    ("darenerf_plugin.models.radiance", None, "ray_box_intersect", "ray sampling"),
    ("darenerf_plugin.models.radiance", None, "stratified_samples", "ray sampling"),
    ("darenerf_plugin.models.occupancy", "OccupancyGrid", "query", "ray sampling"),
    ("darenerf_plugin.fields.plane_field", None, "sample_plane_pairs", "plane sampling"),
    ("darenerf_plugin.fields.mlp", "ColorMLP", "forward", "mlp"),
    ("darenerf_plugin.models.radiance", None, "render_weights", "volume rendering"),
    ("darenerf_plugin.models.radiance", None, "composite", "volume rendering"),
    ("darenerf_plugin.models.radiance", "RadianceModel", "losses", "losses"),
    ("darenerf_plugin.engine.trainer", "Trainer", "_grads_finite", "finite check"),
]


@contextlib.contextmanager
def labelled_step() -> Iterator[None]:
    """record_function ranges around the step's parts, for the duration of the block."""
    saved = []
    try:
        for mod_name, cls_name, attr, label in PATCHES:
            owner = importlib.import_module(mod_name)
            if cls_name is not None:
                owner = getattr(owner, cls_name)
            fn = getattr(owner, attr)
            saved.append((owner, attr, fn))
            setattr(owner, attr, _wrap(fn, label))
        saved.append((torch.Tensor, "backward", torch.Tensor.backward))
        torch.Tensor.backward = _wrap(torch.Tensor.backward, "backward")  # type: ignore[method-assign]
        yield
    finally:
        for owner, attr, fn in reversed(saved):
            setattr(owner, attr, fn)


def _time_of(evt: Any, device: torch.device) -> float:
    if device.type == "cuda":
        return float(getattr(evt, "device_time_total", getattr(evt, "cuda_time_total", 0.0)))
    return float(evt.cpu_time_total)


def run_breakdown(methods: list[str], data: Path, case: Case, args: argparse.Namespace, tmp: Path,
                  device: torch.device) -> dict[str, Any]:
    from torch.profiler import ProfilerActivity, profile

    out = {}
    for m in methods:
        tr = build_trainer(m, data, case, args, tmp)
        step = step_fn(tr)
        with labelled_step():
            for _ in range(args.warmup):
                step()
            acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.type == "cuda" else [])
            total = 0.0
            with profile(activities=acts) as prof:
                for _ in range(args.repeats):
                    total += benchlib.timed(step, device)
        events = {e.key: e for e in prof.key_averages()}
        n = args.repeats
        ms = lambda key: _time_of(events[key], device) / 1e3 / n if key in events else 0.0  # noqa: E731
        parts = {k: ms(k) for k in _TOP[:-1]}
        parts["optimizer"] = sum(ms(k) for k in _OPT_KEYS)
        fwd = {k: ms(k) for k in _FORWARD}
        fwd["forward other"] = max(parts["forward"] - sum(fwd.values()), 0.0)
        bwd_nodes = {k.split(": ", 1)[1]: _time_of(e, device) / 1e3 / n for k, e in events.items()
                     if k.startswith("autograd::engine::evaluate_function: ")}
        groups = {"DTCWT": ("Level1", "QShift", "Dtcwt", "DTCWT"),
                  "plane sampling": ("PlaneSample", "PlanePairSample", "EmbeddingBag", "GridSampler")}
        bwd = {g: sum(v for k, v in bwd_nodes.items() if any(p in k for p in pats)) for g, pats in groups.items()}
        bwd["other"] = max(parts["backward"] - sum(bwd.values()), 0.0)
        step_ms = 1e3 * total / n
        out[m] = {"step_ms_profiled": step_ms, "parts_ms": parts, "forward_ms": fwd, "backward_ms": bwd,
                  "step_other_ms": max(step_ms - sum(parts.values()), 0.0),
                  "top_backward_nodes_ms": dict(sorted(bwd_nodes.items(), key=lambda kv: -kv[1])[:8])}
        tr.logger.close()
        del tr
    return {"case": dataclasses.asdict(case), "label": case.label(), "methods": out,
            "time_kind": "CUDA device time" if device.type == "cuda" else "CPU time"}


def print_breakdown(res: dict[str, Any]) -> None:
    print(f"\n## Step-time breakdown, ms per step ({res['label']}; torch.profiler, {res['time_kind']})\n")
    methods = list(res["methods"])
    keys = ([("data", "parts_ms", "data")]
            + [(f"forward: {k}", "forward_ms", k) for k in _FORWARD + ["forward other"]]
            + [("losses (TV, L1, mask)", "parts_ms", "losses")]
            + [(f"backward: {k}", "backward_ms", k) for k in ("DTCWT", "plane sampling", "other")]
            + [("finite-gradient check", "parts_ms", "finite check"),
               ("optimizer (step + zero_grad)", "parts_ms", "optimizer"),
               ("rest of the step", "step_other_ms", None), ("step (profiled)", "step_ms_profiled", None)])
    rows = []
    for name, group, key in keys:
        cells: list[Any] = [name]
        for m in methods:
            r = res["methods"][m]
            v = r[group] if key is None else r[group][key]
            share = v / r["step_ms_profiled"] if r["step_ms_profiled"] else 0.0
            cells.append(f"{v:.1f} ({share:.0%})")
        rows.append(cells)
    print(benchlib.markdown_table(["part", *methods], rows))
    for m in methods:
        top = ", ".join(f"{k} {v:.1f}" for k, v in res["methods"][m]["top_backward_nodes_ms"].items())
        print(f"\n{m}: slowest backward nodes (ms/step): {top}")


# ------------------------------------------------------------------------------------------------------ scaling
def run_scaling(methods: list[str], data: Path, base: Case, args: argparse.Namespace, tmp: Path,
                device: torch.device) -> dict[str, Any]:
    # samples per ray of the base case, held fixed by the "planes" factor
    probe = build_trainer(methods[0], data, base, args, tmp)
    base_samples = int(probe.model.stats()["samples_per_ray"])
    probe.logger.close()
    del probe
    factors: dict[str, list[Case]] = {}
    if "batch" in args.scale_factors:
        factors["batch"] = [dataclasses.replace(base, batch=v) for v in args.scale_batch]
    if "planes" in args.scale_factors:
        factors["planes"] = [dataclasses.replace(base, grid=v, samples=base_samples) for v in args.scale_planes]
    if "grid" in args.scale_factors:
        factors["grid"] = [dataclasses.replace(base, grid=v) for v in args.scale_planes]
    if "frames" in args.scale_factors:
        factors["frames"] = [dataclasses.replace(base, time_grid=v) for v in args.scale_frames]
    value = {"batch": lambda c: c.batch, "planes": lambda c: c.grid, "grid": lambda c: c.grid,
             "frames": lambda c: c.time_grid}
    out: dict[str, Any] = {"base": dataclasses.asdict(base), "fixed_samples_per_ray": base_samples, "factors": {}}
    for fname, cases in factors.items():
        per_method: dict[str, Any] = {}
        for m in methods:
            pts = []
            for c in cases:
                tr = build_trainer(m, data, c, args, tmp)
                step = step_fn(tr)
                for _ in range(args.warmup):
                    step()
                t = benchlib.stats([benchlib.timed(step, device) for _ in range(args.repeats)])
                pts.append({"value": value[fname](c), "step_s": t["median"],
                            "samples_per_ray": tr.model.stats()["samples_per_ray"]})
                tr.logger.close()
                del tr
            per_method[m] = {"points": pts, "loglog_slope": benchlib.loglog_slope(
                [p["value"] for p in pts], [p["step_s"] for p in pts])}
        out["factors"][fname] = per_method
    return out


def print_scaling(res: dict[str, Any]) -> None:
    b = res["base"]
    print(f"\n## Scaling of the step time (base: grid {b['grid']}^3, T {b['time_grid']}, batch {b['batch']}; "
          f"'planes' holds {res['fixed_samples_per_ray']} samples/ray, 'grid' lets them follow the grid)\n")
    rows = []
    for fname, per_method in res["factors"].items():
        for m, r in per_method.items():
            pts = " ".join(f"{p['value']}:{1e3 * p['step_s']:.0f}ms" for p in r["points"])
            rows.append([fname, m, pts, r["loglog_slope"]])
    print(benchlib.markdown_table(["factor", "method", "value: step time", "log-log slope"], rows))


# ------------------------------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    benchlib.add_common_args(ap, repeats=5)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="scene (default: the bundled twister)")
    ap.add_argument("--methods", nargs="+", default=None,
                    help="default: darenerf, darenerf-s and the scene's baseline (from the registry)")
    ap.add_argument("--grid", type=int, default=64, help="voxels per axis of the fixed grid")
    ap.add_argument("--time-grid", type=int, default=16, help="time samples of the spatio-temporal planes")
    ap.add_argument("--batch", type=int, nargs="+", default=[1024], help="rays per step (several: one table each)")
    ap.add_argument("--samples", type=int, default=None, help="cap on samples per ray (default: the grid rule)")
    ap.add_argument("--workload", choices=["dense", "configured"], default="dense")
    ap.add_argument("--render-chunk", type=int, default=-1, help="rays per render chunk (-1: the automatic chunk)")
    ap.add_argument("--seed", type=int, default=42)
    ap.add_argument("--sections", nargs="+", default=["throughput", "breakdown", "scaling"],
                    choices=["throughput", "breakdown", "scaling"])
    ap.add_argument("--upstream", action="store_true",
                    help="throughput only, at batch 4096 and 1024 and grid 200^3/T 24 (dynamic) or 300^3 (static)")
    ap.add_argument("--scale-methods", nargs="+", default=None, help="default: darenerf and the baseline")
    ap.add_argument("--scale-factors", nargs="+", default=["batch", "planes", "frames"],
                    choices=["batch", "planes", "grid", "frames"])
    ap.add_argument("--scale-batch", type=int, nargs="+", default=[256, 512, 1024])
    ap.add_argument("--scale-planes", type=int, nargs="+", default=[32, 48, 64])
    ap.add_argument("--scale-frames", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--train-args", nargs=argparse.REMAINDER, default=[],
                    help="extra darenerf-train flags for every model (last option)")
    args = ap.parse_args(argv)
    device = benchlib.setup(args)

    from darenerf_plugin.launch import scene_info
    from darenerf_plugin.report.modes import baseline_for

    data = args.data.expanduser().resolve()
    scene = scene_info(data)
    base_method = baseline_for("darenerf", scene)
    methods = args.methods or ["darenerf", "darenerf-s"] + ([base_method] if base_method else [])
    if not scene.dynamic:
        args.time_grid = 1  # no time planes (TensoRF lines)
        args.scale_factors = [f for f in args.scale_factors if f != "frames"]
    if args.upstream:
        args.sections = ["throughput"]
        args.grid, args.time_grid = (200, 24) if scene.dynamic else (300, 1)
        args.batch = [4096, 1024]
    result: dict[str, Any] = {"machine": benchlib.machine_info(device, args.threads),
                              "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
                              "scene": {"data": str(data), "kind": scene.kind, "family": scene.family},
                              "methods": methods}
    print(f"# bench_throughput on {data.name} ({scene.kind}), {device}, {args.threads} threads, "
          f"{benchlib.cpu_model()}; repeats {args.repeats}, warmup {args.warmup}, workload {args.workload}")
    with tempfile.TemporaryDirectory(prefix="bench_throughput_") as d:
        tmp = Path(d)
        if "throughput" in args.sections:
            result["throughput"] = []
            for b in args.batch:
                case = Case(args.grid, args.time_grid, b, args.samples)
                res = run_throughput(methods, data, case, args, tmp, device, scene)
                print_throughput(res)
                result["throughput"].append(res)
        base = Case(args.grid, args.time_grid, args.batch[0], args.samples)
        if "breakdown" in args.sections:
            result["breakdown"] = run_breakdown(methods, data, base, args, tmp, device)
            print_breakdown(result["breakdown"])
        if "scaling" in args.sections:
            sm = args.scale_methods or ["darenerf"] + ([base_method] if base_method else [])
            result["scaling"] = run_scaling(sm, data, base, args, tmp, device)
            print_scaling(result["scaling"])
    benchlib.write_json(args.json, result)
    return result


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
