"""Diagnostics of a multi-view video scene (Plenoptic / Neural 3D Video layout) and of a run trained on it.

Shows where the video path goes wrong on a rig:

* **geometry** (from the data alone): the scene box and near/far the rays are clipped to, against every camera's
  frustum between its own near/far bounds; how much of each frustum lies inside the box; a top (x-z) and side
  (y-z) view with the box, the frusta, the camera centres and, for a run, the occupancy grid's footprint;
* **importance weights**: the ISG and IST weights of the run's (or the quick preset's) hierarchical sampler as
  images, per training camera at three frames, each camera's / frame's share of the draws per stage, and the
  share of the draws on the still pixels (within ``--moving-threshold`` of their camera's temporal median);
* **a run** (``--run``): per-camera training PSNR (``--train-frames`` frames each), per-frame test PSNR (every
  test frame), the test PSNR of the moving and of the static pixels apart (a pixel of a test frame is moving where
  it leaves the test clip's temporal median by more than ``--moving-threshold``), the mean error over the test
  frames as an image, and ground truth / render / error / expected depth / accumulation images of the test camera.

Writes ``summary.json`` and PNG figures into ``--output`` and prints a short table.

Usage::

    python benchmarks/diag_video.py --data ../shared/data/plenoptic/studio --output outputs/diag/studio
    python benchmarks/diag_video.py --run outputs/studio-run --output outputs/diag/studio-run [--train-frames 3]
        [--test-every 1]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from darenerf_plugin.data.datamanager import DataManager
from darenerf_plugin.data.importance import HierarchicalSamplerConfig, build_table, temporal_median
from darenerf_plugin.data.video_cache import VideoFrameSource
from darenerf_plugin.eval.metrics import psnr
from darenerf_plugin.kernels.rays import pixel_rays


# ------------------------------------------------------------------------------------------------ geometry
def frustum_corners(data, i: int, depths: tuple[float, float]) -> np.ndarray:
    """(2, 4, 3) world positions of image ``i``'s corners at two z-depths."""
    cam = data.cameras
    c2w = cam.c2w[i].double().numpy()
    fx, fy, cx, cy = (float(getattr(cam, k)[i]) for k in ("fx", "fy", "cx", "cy"))
    w, h = int(cam.width[i]), int(cam.height[i])
    uv = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
    out = []
    for z in depths:
        pts = np.stack([(uv[:, 0] - cx) / fx * z, -(uv[:, 1] - cy) / fy * z, np.full(4, -z)], -1)
        out.append(pts @ c2w[:, :3].T + c2w[:, 3])
    return np.stack(out)


def camera_table(data, names: list[str], bounds: np.ndarray | None) -> list[dict]:
    """Per camera: centre, depth bounds and the fraction of its frustum (between its bounds) inside the box."""
    frames = data.images.frames_per_camera if isinstance(data.images, VideoFrameSource) else 1
    rows = []
    for c, name in enumerate(names):
        i = c * frames
        centre = data.cameras.c2w[i, :, 3].double().numpy()
        rows.append({"camera": name, "image": i, "centre": centre.round(4).tolist(),
                     "bounds": None if bounds is None else [round(float(b), 4) for b in bounds[c]]})
    return rows


def frustum_inside_fraction(data, plan, i: int, near_z: float, far_z: float, n: int = 24) -> float:
    """Fraction of a regular sample of image ``i``'s frustum between z-depths near_z..far_z that lies inside the
    plan's box (world space; NDC plans are checked in NDC)."""
    h, w = data.images.hw
    rows = torch.linspace(0, h - 1, n).round().long().repeat_interleave(n)
    cols = torch.linspace(0, w - 1, n).round().long().repeat(n)
    img = torch.full_like(rows, i)
    cam = data.cameras
    o, d = pixel_rays(cam.c2w[img], cam.fx[img], cam.fy[img], cam.cx[img], cam.cy[img], cols, rows)
    z = torch.linspace(near_z, far_z, n, dtype=torch.float64)
    # d has z-component -1 in camera space for pinhole rays: distance along d of z-depth z is z / (-d_cam.z) = z
    dcam_z = -(d.double() * cam.c2w[img, :, 2].double()).sum(-1)
    pts = o.double()[:, None] + (z[None] / dcam_z[:, None])[..., None] * d.double()[:, None]
    if plan.ndc:
        focal = data.ndc_focal
        oo = pts.reshape(-1, 3)
        pts = torch.stack([-focal / (w / 2) * oo[:, 0] / oo[:, 2], -focal / (h / 2) * oo[:, 1] / oo[:, 2],
                           1 + 2 * 1.0 / oo[:, 2]], -1)
    box = torch.tensor(plan.box, dtype=torch.float64)
    inside = ((pts >= box[0]) & (pts <= box[1])).all(-1)
    return float(inside.double().mean())


def plot_geometry(path: Path, data, names, bounds, plan, occupancy=None) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5))
    FigureCanvasAgg(fig)
    frames = data.images.frames_per_camera
    box = np.array(plan.box)
    for k, (ax_i, label) in enumerate(((0, "x"), (1, "y"))):
        ax = fig.add_subplot(1, 2, k + 1)
        if occupancy is not None and not plan.ndc:
            grid, aabb = occupancy
            # collapse the axis not shown: (X, Y, Z) grid -> (X, Z) for the top view, (Y, Z) for the side view
            proj = grid.any(dim=1).float().numpy() if ax_i == 0 else grid.any(dim=0).float().numpy()
            ax.imshow(proj, origin="lower", cmap="Greys", alpha=0.5, aspect="auto",
                      extent=(float(aabb[0, 2]), float(aabb[1, 2]), float(aabb[0, ax_i]), float(aabb[1, ax_i])))
        if not plan.ndc:  # an NDC box is in NDC units, not in this world frame (its share is in the table)
            ax.plot([box[0, 2], box[1, 2], box[1, 2], box[0, 2], box[0, 2]],
                    [box[0, ax_i], box[0, ax_i], box[1, ax_i], box[1, ax_i], box[0, ax_i]], "k-", lw=1.5,
                    label="box")
        for c, name in enumerate(names):
            i = c * frames
            nz, fz = (bounds[c] if bounds is not None else (plan.near, plan.far))
            fc = frustum_corners(data, i, (float(nz), float(fz)))
            centre = data.cameras.c2w[i, :, 3].numpy()
            col = f"C{c % 10}"
            for j in range(4):
                ax.plot([centre[2], fc[1, j, 2]], [centre[ax_i], fc[1, j, ax_i]], color=col, lw=0.5, alpha=0.6)
            ax.plot(fc[0, [0, 1, 2, 3, 0], 2], fc[0, [0, 1, 2, 3, 0], ax_i], color=col, lw=1)
            ax.plot(fc[1, [0, 1, 2, 3, 0], 2], fc[1, [0, 1, 2, 3, 0], ax_i], color=col, lw=1)
            ax.plot([centre[2]], [centre[ax_i]], "o", color=col, ms=3, label=name)
        ax.set_xlabel("z (normalised world)")
        ax.set_ylabel(label)
        ax.set_title(f"{'top' if ax_i == 0 else 'side'} view: box, frusta at each camera's near/far"
                     + (", occupancy" if occupancy is not None and not plan.ndc else ""), fontsize=8)
        if k == 0:
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------------------------------------ weights
def frame_weights(table, camera: int, t: int) -> np.ndarray:
    """One frame's (block) weights (Hb, Wb) from the table's running sums; frame by frame, so that a full-size
    camera's table (300 frames of 1352x1014) is never held whole as float64."""
    return np.diff(np.asarray(table.row_cum[camera][t], dtype=np.float64), axis=-1, prepend=0.0)


class TopShare:
    """Share of the total held by the ``k`` largest values of all frames added, streamed: only the running top k
    (float32) and one frame are in memory at a time."""

    def __init__(self, k: int):
        self.k, self.total, self.top = k, 0.0, np.zeros(0, dtype=np.float32)

    def add(self, frame: np.ndarray) -> None:
        self.total += float(frame.sum(dtype=np.float64))
        held = np.concatenate([self.top, frame.ravel().astype(np.float32)])
        self.top = np.partition(held, held.size - self.k)[-self.k:] if held.size > self.k else held

    def share(self) -> float:
        return float(self.top.sum(dtype=np.float64) / self.total) if self.total > 0 else 0.0


def weight_figures(out: Path, train, sampler: HierarchicalSamplerConfig, names: list[str],
                   still_threshold: float = 0.01) -> dict:
    """ISG (stage-2 gamma) and IST weights per training camera at frames 0, T/2, T-1; shares per camera / frame,
    and the share of the draws that land on still pixels (within ``still_threshold`` of their camera's median)."""
    import imageio.v3 as iio

    src = train.images
    cams = src.cameras
    budget = sampler.chunk_megabytes << 20
    tables = {"isg": build_table(cams, "isg", {"gamma": sampler.isg_gamma_stage2}, 1, budget),
              "ist": build_table(cams, "ist", {"alpha": sampler.ist_alpha, "shift": sampler.ist_shift}, 1, budget)}
    t_count = src.frames_per_camera
    picks = sorted({0, t_count // 2, t_count - 1})
    # one pass over every training frame, each frame's weights decoded once: the still pixels (against the
    # camera's median) and the draws on them, each camera's peak weight and the picked frames for the images, the
    # first camera's top 5 %
    hb, wb = frame_weights(tables["isg"], 0, 0).shape
    still_count, still_mass = 0, {kind: 0.0 for kind in tables}
    peaks = {kind: [0.0] * len(cams) for kind in tables}
    picked: dict[str, list[list[np.ndarray]]] = {kind: [[] for _ in cams] for kind in tables}
    top5 = {kind: TopShare(max(1, t_count * hb * wb // 20)) for kind in tables}
    for c, cam in enumerate(cams):
        clip = cam.array()
        median = temporal_median(clip)
        for t in range(t_count):
            still = ~moving_pixels(clip[t], median, still_threshold)
            still_count += int(still.sum())
            for kind, table in tables.items():
                w = frame_weights(table, c, t)
                still_mass[kind] += float(w[still].sum())
                peaks[kind][c] = max(peaks[kind][c], float(w.max()))
                if t in picks:
                    picked[kind][c].append(w)
                if c == 0:
                    top5[kind].add(w)
    h, w_ = src.hw
    summary = {"still_pixel_share": round(still_count / (len(cams) * t_count * h * w_), 4),
               "still_threshold": still_threshold}
    for kind, table in tables.items():
        tiles = [np.concatenate(picked[kind][c], axis=1) / max(peaks[kind][c], 1e-12) for c in range(len(cams))]
        img = (np.concatenate(tiles, axis=0) * 255).clip(0, 255).astype(np.uint8)
        iio.imwrite(out / f"weights_{kind}.png", img)
        totals = table.frame_totals.reshape(len(cams), t_count)
        share_cam = totals.sum(1) / totals.sum()
        share_frame = totals.sum(0) / totals.sum()
        # how concentrated the draws are: the share of the top 5 % of pixels of one camera
        summary[kind] = {"camera_share": dict(zip(names, share_cam.round(4).tolist())),
                         "frame_share_min_max": [round(float(share_frame.min()), 4),
                                                 round(float(share_frame.max()), 4)],
                         "top5pct_pixels_share_first_camera": round(top5[kind].share(), 4),
                         "still_pixels_draw_share": round(still_mass[kind] / float(table.frame_totals.sum()), 4),
                         "image": f"weights_{kind}.png (rows: cameras; columns: frames {picks}; each row scaled "
                                  "to its camera's maximum)"}
    return summary


# ------------------------------------------------------------------------------------------------ run
def to_u8(x: torch.Tensor) -> np.ndarray:
    return (x.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)


def colormap(x: torch.Tensor, lo: float, hi: float) -> np.ndarray:
    from matplotlib import colormaps

    v = ((x - lo) / max(hi - lo, 1e-12)).clamp(0, 1).numpy()
    return (colormaps["turbo"](v)[..., :3] * 255).astype(np.uint8)


def moving_pixels(frame, median, threshold: float) -> np.ndarray:
    """(H, W) bool: where a frame (H, W, C) leaves its camera's temporal median (``importance.temporal_median``,
    the sampler's lower median) by more than ``threshold``
    (mean over the channels, colours in [0, 1]; uint8 inputs are read as value / 255): the content that moves."""
    def unit(x):
        x = np.asarray(x)
        return x.astype(np.float32) / 255 if x.dtype == np.uint8 else x.astype(np.float32)
    return np.abs(unit(frame) - unit(median)).mean(-1) > threshold


class RegionError:
    """Running squared-error sums over test frames: of the moving and of the static pixels, and per pixel."""

    def __init__(self):
        self.sums = {True: 0.0, False: 0.0}
        self.counts = {True: 0, False: 0}
        self.per_pixel: np.ndarray | None = None
        self.frames = 0

    def add(self, sq_err: np.ndarray, moving: np.ndarray) -> None:
        """One frame's squared error (H, W; mean over RGB) and its moving-pixel mask."""
        for region in (True, False):
            sel = moving == region
            self.sums[region] += float(sq_err[sel].sum())
            self.counts[region] += int(sel.sum())
        self.per_pixel = sq_err.astype(np.float64) if self.per_pixel is None else self.per_pixel + sq_err
        self.frames += 1

    def summary(self) -> dict:
        """PSNR of the moving and of the static pixels (None for a region without pixels), the moving share."""
        def one(region: bool):
            n = self.counts[region]
            return round(float(-10 * np.log10(self.sums[region] / n)), 2) if n else None
        total = self.counts[True] + self.counts[False]
        return {"moving": one(True), "static": one(False),
                "moving_share": round(self.counts[True] / total, 4) if total else None}

    def rms_image(self) -> np.ndarray:
        """(H, W) root mean squared error over the frames added."""
        assert self.per_pixel is not None
        return np.sqrt(self.per_pixel / self.frames)


def static_depth_spread(depths: list[np.ndarray], moving_any: np.ndarray | None) -> dict | None:
    """How much the static part of one camera's view moves in time: a static pixel's surface should stay put, so
    the std over the frames of its expected depth, averaged over the pixels static in every frame, beside their
    median depth. None without two frames or a static pixel."""
    if len(depths) < 2 or moving_any is None or not (~moving_any).any():
        return None
    d = np.stack(depths)[:, ~moving_any]
    return {"mean": round(float(d.std(0).mean()), 4), "median_depth": round(float(np.median(d)), 4),
            "pixels": int((~moving_any).sum()), "frames": len(depths)}


def run_diagnostics(out: Path, run: Path, train_frames: int, test_every: int, chunk: int,
                    moving_threshold: float = 0.01) -> tuple[dict, object]:
    import imageio.v3 as iio

    from darenerf_plugin.engine.loading import load_run

    loaded = load_run(run, device="cpu")
    dm, model = loaded.pipeline.datamanager, loaded.pipeline.model
    result: dict = {"run": str(run), "step": loaded.step, "ray_space": "NDC" if dm.plan.ndc else "world",
                    "model_box": model.aabb.tolist()}

    def render(data, i):
        batch, gt = dm.eval_image(i, data=data)
        o = model.render(batch, chunk=chunk)
        h, w = gt.shape[:2]
        return o["rgb"].view(gt.shape).clamp(0, 1), gt, o["depth"].view(h, w), o["accumulation"].view(h, w)

    with torch.no_grad():
        train = dm.train
        t_count = train.images.frames_per_camera
        names = train.metadata.get("split_cameras", [])
        picks = sorted({int(round(x)) for x in np.linspace(0, t_count - 1, train_frames)})
        per_cam = {}
        for c, name in enumerate(names):
            vals = [float(psnr(*render(train, c * t_count + t)[:2])) for t in picks]
            per_cam[name] = round(float(np.mean(vals)), 2)
        result["train_psnr_per_camera"] = per_cam
        result["train_frames"] = picks
        test = dm.test
        frames, rows, depths, moving_any = [], [], [], None
        regions = RegionError()
        t_test = test.images.frames_per_camera
        medians = [temporal_median(cam.array()) for cam in test.images.cameras]
        show = sorted({0, t_test // 2, t_test - 1})
        for i in range(len(test.images)):
            if i % t_test % test_every and i % t_test not in show:
                continue
            pred, gt, depth, acc = render(test, i)
            frames.append(round(float(psnr(pred, gt)), 2))
            moving = moving_pixels(gt.numpy(), medians[i // t_test], moving_threshold)
            regions.add(((pred - gt) ** 2).mean(-1).numpy(), moving)
            if i // t_test == 0:  # the first test camera's frames: how much its static geometry moves in time
                depths.append(depth.numpy())
                moving_any = moving if moving_any is None else moving_any | moving
            if i % t_test in show:
                rows.append((pred, gt, depth, acc))
        # moving vs static pixels: each test frame against its camera's temporal median (ground truth alone)
        result["test_psnr_by_region"] = {**regions.summary(), "threshold": moving_threshold}
        rms = regions.rms_image()
        iio.imwrite(out / "test_error_mean.png",
                    np.repeat((np.clip(rms / max(float(np.quantile(rms, 0.99)), 1e-8), 0, 1) * 255 + 0.5)
                              .astype(np.uint8)[..., None], 3, axis=-1))
        result["test_error_image"] = ("test_error_mean.png (root mean squared error over the test frames, "
                                      "white = its 99th percentile)")
        names_done = [n for i, n in enumerate(test.image_names) if not (i % t_test % test_every) or i % t_test in show]
        result["test_psnr_per_frame"] = dict(zip(names_done, frames))
        result["test_psnr_mean"] = round(float(np.mean(frames)), 2)
        lo = float(np.min([r[2].quantile(0.02) for r in rows]))
        hi = float(np.max([r[2].quantile(0.98) for r in rows]))
        grid = [np.concatenate([to_u8(gt), to_u8(pred), to_u8((pred - gt).abs() * 4), colormap(depth, lo, hi),
                                to_u8(acc[..., None].expand(-1, -1, 3))], axis=1) for pred, gt, depth, acc in rows]
        iio.imwrite(out / "test_camera.png", np.concatenate(grid, axis=0))
        result["test_camera_image"] = (f"test_camera.png (rows: test frames {show}; columns: ground truth, render, "
                                       f"4x |error|, expected depth {lo:.3g}..{hi:.3g} (turbo), accumulation)")
        depth_all = torch.stack([r[2] for r in rows])
        acc_all = torch.stack([r[3] for r in rows])
        result["test_depth_5_50_95"] = [round(float(depth_all.quantile(q)), 3) for q in (0.05, 0.5, 0.95)]
        result["test_accumulation_mean"] = round(float(acc_all.mean()), 4)
        spread = static_depth_spread(depths, moving_any)
        if spread is not None:
            result["test_static_depth_time_std"] = spread
        if model.occupancy.active:
            result["occupied_fraction"] = round(float(model.occupancy.grid.float().mean()), 4)
        if model.context.dynamic:
            result["occupancy_culling"] = occupancy_culling(model, t_count)
    return result, loaded


def occupancy_culling(model, num_frames: int) -> dict:
    """What the run's occupancy rule culls: the occupancy grid recomputed now, over the rule's times (the config's
    ``num_times``) and over every training frame's time, at the model's current resolution. A voxel occupied at
    some frame but not at the rule's times is real content the rule would cull."""
    occ_cfg = model.config.occupancy
    state = model.field.prepare()
    reso = tuple(min(int(r), occ_cfg.max_reso) for r in model.reso.tolist())
    step, _ = model._step_and_samples()
    grids = {}
    for label, times in (("rule", model.occupancy_times()), ("every frame", torch.linspace(-1, 1, num_frames))):
        g = type(model.occupancy)()
        g.update(lambda x, t: model.field.density(state, x, t), reso, step, model.config.distance_scale,
                 occ_cfg.threshold, times)
        grids[label] = g.grid if g.active else torch.zeros(reso, dtype=torch.bool)
    missed = grids["every frame"] & ~grids["rule"]
    return {"reso": list(reso), "rule_times": len(model.occupancy_times()), "frames": num_frames,
            "occupied_rule": round(float(grids["rule"].float().mean()), 4),
            "occupied_every_frame": round(float(grids["every frame"].float().mean()), 4),
            "culled_real_voxels": int(missed.sum()),
            "culled_share_of_occupied": round(float(missed.sum()) / max(1, int(grids["every frame"].sum())), 5)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, help="a Plenoptic scene folder (geometry and weights from the data alone)")
    ap.add_argument("--run", type=Path, help="a run folder (its own data, ray space, sampler, checkpoint)")
    ap.add_argument("--output", type=Path, required=True)
    ap.add_argument("--train-frames", type=int, default=3, help="frames per training camera for their PSNR")
    ap.add_argument("--test-every", type=int, default=1, help="test PSNR of every N-th test frame (1 = all)")
    ap.add_argument("--moving-threshold", type=float, default=0.01,
                    help="a pixel is moving where it leaves its clip's temporal median by more than this "
                         "(mean over RGB, colours in [0, 1]): the test PSNR is also given for the moving and the "
                         "static pixels apart, and the ISG / IST weights' share of the draws on the still ones")
    ap.add_argument("--no-weights", action="store_true", help="skip the ISG / IST figures")
    ap.add_argument("--chunk", type=int, default=8192)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    if (args.data is None) == (args.run is None):
        ap.error("give exactly one of --data and --run")
    torch.set_num_threads(args.threads)
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    occupancy = None
    if args.run is not None:
        res, loaded = run_diagnostics(out, args.run, args.train_frames, args.test_every, args.chunk,
                                       args.moving_threshold)
        summary.update(res)
        dm = loaded.pipeline.datamanager
        train, plan, cfg = dm.train, dm.plan, loaded.config
        model = loaded.pipeline.model
        if model.occupancy.active:
            occupancy = (model.occupancy.grid.cpu(), model.aabb.cpu())
        sampler = cfg.datamanager.sampler
    else:
        from darenerf_plugin.data_parsers.plenoptic import PlenopticDataParserConfig
        from darenerf_plugin.method_configs.baselines import hexplane_config

        parser = PlenopticDataParserConfig(data=args.data).setup()
        train = parser.get_outputs("train")
        cfg = hexplane_config("quick", parser.scene_info())
        dm_cfg = cfg.datamanager
        dm = DataManager(dm_cfg, train, None, cfg.max_steps, torch.device("cpu"), training=False)
        plan = dm.plan
        sampler = dm_cfg.sampler
    names = train.metadata.get("split_cameras", [])
    raw = train.metadata.get("raw_bounds")
    scale = train.metadata.get("scale")
    all_names = train.metadata.get("cameras", names)
    bounds = None
    if raw is not None and scale is not None:
        bounds = np.array([np.asarray(raw)[all_names.index(n)] for n in names]) * float(scale)
    cams = camera_table(train, names, bounds)
    frames = train.images.frames_per_camera
    for row, c in zip(cams, range(len(names))):
        nz, fz = bounds[c] if bounds is not None else (plan.near, plan.far)
        row["frustum_inside_box"] = round(frustum_inside_fraction(train, plan, c * frames, float(nz), float(fz)), 4)
    summary["ray_plan"] = {"ndc": plan.ndc, "box": plan.box, "near": plan.near, "far": plan.far,
                           "notes": [list(n) for n in plan.notes]}
    summary["cameras"] = cams
    plot_geometry(out / "geometry.png", train, names, bounds, plan, occupancy)
    if isinstance(sampler, HierarchicalSamplerConfig) and not args.no_weights:
        summary["weights"] = weight_figures(out, train, sampler, names, args.moving_threshold)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"ray space {'NDC' if plan.ndc else 'world'}; box {np.round(plan.box, 3).tolist()}; "
          f"near/far {plan.near:.3g}/{plan.far:.3g}")
    for row in cams:
        extra = ""
        if "train_psnr_per_camera" in summary:
            extra = f"  train PSNR {summary['train_psnr_per_camera'].get(row['camera'], float('nan')):6.2f}"
        print(f"  {row['camera']}: centre {row['centre']}, bounds {row['bounds']}, "
              f"frustum inside box {row['frustum_inside_box']:.1%}{extra}")
    if "test_psnr_per_frame" in summary:
        vals = list(summary["test_psnr_per_frame"].values())
        print(f"  test PSNR mean {summary['test_psnr_mean']:.2f}, per frame min {min(vals):.2f} max {max(vals):.2f}; "
              f"depth 5/50/95 % {summary['test_depth_5_50_95']}, accumulation {summary['test_accumulation_mean']}")
        r = summary["test_psnr_by_region"]
        print(f"  test PSNR of moving pixels {r['moving']} ({r['moving_share']:.1%} of them), static {r['static']}")
        if "test_static_depth_time_std" in summary:
            d = summary["test_static_depth_time_std"]
            print(f"  static pixels' depth over time: std {d['mean']} (median depth {d['median_depth']}; "
                  f"{d['pixels']} pixels static in all {d['frames']} frames)")
    if "occupancy_culling" in summary:
        print(f"  occupancy now: {summary['occupancy_culling']}")
    if "weights" in summary:
        print(f"  still pixels (within {summary['weights']['still_threshold']} of their median): "
              f"{summary['weights']['still_pixel_share']:.1%} of the training pixels")
        for kind, w in summary["weights"].items():
            if not isinstance(w, dict):
                continue
            print(f"  {kind}: camera share {w['camera_share']}, frame share {w['frame_share_min_max']}, "
                  f"top 5 % pixels {w['top5pct_pixels_share_first_camera']:.1%} of the first training camera's weight, "
                  f"{w['still_pixels_draw_share']:.1%} of the draws on still pixels")
    print(f"figures and summary.json in {out}")


if __name__ == "__main__":
    main()
