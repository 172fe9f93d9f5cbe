"""``darenerf-render --run DIR [--path spiral|orbit|interpolate|PATH.json] [--outputs rgb depth accumulation]``:
render the test views (PNG + mp4) and, for dynamic scenes, a fixed-view sweep through time; or a camera path."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.configs.checks import check_config, flag, ray_chunk
from darenerf_plugin.cli.common import cli_errors, run_dir_arg

PROG = "darenerf-render"


@dataclasses.dataclass
class RenderArgs:
    """Render a trained run. Without --path: every test view to PNG (with its ground truth) and an mp4 of them, and
    for a dynamic scene a sweep through time seen from one fixed test camera. With --path: a novel-view video along
    a camera path (nerfstudio's camera-path JSON, e.g. saved from a viewer, or one made here), written as PNG frames,
    an mp4 and, for made paths, the path itself as camera-path JSON (<name>.camera_path.json) to edit and reuse."""

    run: Path
    """The run folder."""
    data: Path | None = None
    """The dataset folder, when it has moved since training (default: the folder recorded in the run's
    config.json; the checkpoint is still checked against that config)."""
    output: Path | None = None
    """Output folder (default: <run>/renders)."""
    path: str | None = None
    """Camera path: spiral (NeRF's LLFF spiral around the average training camera), orbit (one turn around the
    point the cameras look at, at their mean height and distance), interpolate (through the test cameras in order),
    or a nerfstudio camera-path JSON file (poses in the run's world, as nerfstudio's viewer saves them)."""
    frames: int = 120
    """Frames of a made path (spiral, orbit, interpolate); a JSON path has its own."""
    width: int | None = None
    """Render width in pixels of a --path render (default: the JSON path's render_width, else the training
    images'). With only one of --width / --height given, the other keeps the aspect ratio."""
    height: int | None = None
    """Render height in pixels (default as --width)."""
    fps: float | None = None
    """Frame rate of the videos (default: a JSON path's frames / seconds, 30 for made paths, 10 for test views)."""
    time: Literal["auto", "sweep", "fixed"] = "auto"
    """Dynamic scenes along a path: sweep = time runs from 0 to 1 over the path; fixed = --fixed-time throughout;
    auto = the path's own times (camera-path render_time; interpolate: the test cameras' times), else sweep."""
    fixed_time: float = 0.0
    """The time of --time fixed, in [0, 1]."""
    outputs: tuple[Literal["rgb", "depth", "accumulation"], ...] = ("rgb",)
    """What to write per frame: rgb; depth (turbo colour map PNG + raw values, expected ray distance; NDC scenes:
    z-depth of the normalised world); accumulation (opacity, grey PNG). Each output also gets its own mp4."""
    depth_format: Literal["npy", "png16"] = "npy"
    """Raw depth files: float32 .npy, or 16-bit PNG holding depth x --depth-png-scale."""
    depth_png_scale: float = 1000.0
    """16-bit PNG depth units per world unit (1000: millimetres for metric scenes, the TUM RGB-D convention)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to render."""
    chunk: int = -1
    """Rays per rendering chunk; -1 = automatic (on CPU about 2^19 sample slots, e.g. 950 rays at 550 samples per ray,
    which renders 1.7-2x faster than 8192-ray chunks; on CUDA 8192)."""
    sweep_frames: int = 60
    """Frames of the time sweep (dynamic scenes, without --path)."""
    sweep_view: int = 0
    """Index of the test camera the time sweep is seen from."""


def _size(args: RenderArgs, default_w: int, default_h: int) -> tuple[int, int]:
    """--width / --height, the other side keeping the aspect ratio of the default size when one is missing."""
    w, h = args.width, args.height
    if w is None and h is None:
        return default_w, default_h
    if w is None:
        w = max(1, round(h * default_w / default_h))  # type: ignore[operator]
    if h is None:
        h = max(1, round(w * default_h / default_w))
    return w, h


def _size_flags(args: RenderArgs) -> bool:
    return args.width is not None or args.height is not None


def check_flags(args: RenderArgs) -> None:
    """Every flag that can be checked without the run (so that none fails after frames are written)."""
    from darenerf_plugin.errors import ConfigError

    check_config(args)  # every float flag finite (a NaN --fps or --depth-png-scale passes the bounds below)
    if not 0 <= args.fixed_time <= 1:
        raise ConfigError(f"--fixed-time must be in [0, 1], got {args.fixed_time}")
    if args.depth_png_scale <= 0:
        raise ConfigError(f"--depth-png-scale must be positive, got {args.depth_png_scale}")
    if args.fps is not None and args.fps <= 0:
        raise ConfigError(f"--fps must be positive, got {args.fps}")
    for name, problem in ray_chunk("chunk", args.chunk):
        raise ConfigError(f"{flag([name])} {problem}")
    if not args.outputs:
        raise ConfigError("--outputs needs at least one of rgb, depth, accumulation")
    for name, value in (("--width", args.width), ("--height", args.height)):
        if value is not None and value < 1:
            raise ConfigError(f"{name} must be positive, got {value}")
    if args.path is None and _size_flags(args):
        # test views are rendered at the size of their ground truth images, which they are written beside
        raise ConfigError("--width / --height apply to --path renders only; the test views render at the size "
                          "of their images")
    if args.path in ("spiral", "orbit", "interpolate") and args.frames < 2:
        raise ConfigError(f"--frames must be >= 2, got {args.frames}")
    if args.sweep_frames < 1:
        raise ConfigError(f"--sweep-frames must be >= 1, got {args.sweep_frames}")
    if args.sweep_view < 0:
        raise ConfigError(f"--sweep-view must be >= 0, got {args.sweep_view}")


def check_size(width: int, height: int, source: str | Path) -> None:
    """Refuse a render size no frame can be rendered at, before anything is rendered. ``source`` says where the
    size came from: the camera-path file (a Path: its fields are named) or the flags that set it."""
    from darenerf_plugin.engine.render import physical_memory, render_size_problem
    from darenerf_plugin.errors import ConfigError, DataError

    problem = render_size_problem(width, height, physical_memory())
    if problem is None:
        return
    if isinstance(source, Path):
        raise DataError(source, "render_width/render_height", problem)
    raise ConfigError(f"{source}: {problem}")


def make_path(loaded, args: RenderArgs):  # noqa: ANN001, ANN201
    """The camera path --path spiral / orbit / interpolate makes for the loaded run, and its name."""
    import numpy as np

    from darenerf_plugin.data.poses import average_pose
    from darenerf_plugin.engine import camera_paths as cp
    from darenerf_plugin.errors import ConfigError

    dm = loaded.pipeline.datamanager
    train = dm.train
    th, tw = train.images.hw
    w, h = _size(args, tw, th)
    check_size(w, h, "--width / --height" if _size_flags(args) else "the training images' size")
    c2w = train.cameras.c2w.double().numpy()
    fx, fy = float(train.cameras.fx[0]) * w / tw, float(train.cameras.fy[0]) * h / th
    box = train.scene_box.double().numpy()
    if args.path == "spiral":
        bounds = train.metadata.get("bounds")
        if bounds is not None:  # forward-facing captures: NeRF's focus depth from the depth bounds
            depth = cp.llff_focus_depth(np.asarray(bounds))
        else:
            avg = average_pose(c2w)
            depth = float(max((avg[:, 3] - cp.orbit_centre(c2w, box)) @ avg[:, 2], 1e-3))
        path = cp.spiral(c2w, args.frames, depth, fx, fy, w, h)
    elif args.path == "orbit":
        path = cp.orbit(c2w, args.frames, cp.orbit_centre(c2w, box), fx, fy, w, h)
    else:
        test = dm.test
        if test is None or len(test.images) < 2:
            raise ConfigError("--path interpolate needs at least two test cameras")
        times = None if test.cameras.times is None else test.cameras.times.double().numpy()
        path = cp.interpolate(test.cameras.c2w.double().numpy(), test.cameras.fx.double().numpy(),
                              test.cameras.fy.double().numpy(), args.frames, w, h, (tw, th), times)
    path.fps = args.fps or 30.0
    return path, args.path


def read_path(args: RenderArgs):  # noqa: ANN201
    """The camera-path JSON file --path names, at the size asked for (read before the run loads: its errors come
    first and cost nothing)."""
    from darenerf_plugin.engine import camera_paths as cp

    file = Path(args.path)  # type: ignore[arg-type]
    path = cp.read_camera_path(file)
    if _size_flags(args):
        path = cp.resized(path, *_size(args, path.width, path.height))
    check_size(path.width, path.height, "--width / --height" if _size_flags(args) else file)
    path.fps = args.fps or path.fps or 30.0
    return path, file.stem


def main(args: RenderArgs) -> list[Path]:
    from darenerf_plugin.engine.camera_paths import write_camera_path
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.engine.render import (RenderOptions, path_times, render_camera_path, render_test_views,
                                               render_time_sweep)
    from darenerf_plugin.errors import ConfigError

    # everything is checked before the first frame is rendered: a bad flag never leaves frames behind
    check_flags(args)
    outputs = tuple(dict.fromkeys(args.outputs))
    run = run_dir_arg(args.run)
    made = args.path in ("spiral", "orbit", "interpolate")
    if args.path is not None and not made and not Path(args.path).is_file():
        raise ConfigError(f"--path {args.path}: neither spiral, orbit, interpolate nor a camera-path JSON file")
    read = read_path(args) if args.path is not None and not made else None
    loaded = load_run(run, device=args.device, data=args.data)
    out = args.output or run / "renders"
    options = RenderOptions(outputs=outputs, depth_format=args.depth_format, depth_png_scale=args.depth_png_scale,
                            chunk=args.chunk, fps=args.fps or 10.0)
    if args.path is not None:
        path, name = read if read is not None else make_path(loaded, args)
        options = dataclasses.replace(options, fps=path.fps)
        if loaded.pipeline.datamanager.train.dynamic:  # the times rendered are part of the path (and its JSON)
            path.times = path_times(path, args.time, args.fixed_time)
        for note in path.notes:
            print(f"  {note}")
        written = render_camera_path(loaded, path, out, name, options)
        if made:
            write_camera_path(path, out / f"{name}.camera_path.json")
            written.append(out / f"{name}.camera_path.json")
        videos = [str(p) for p in written if p.suffix == ".mp4"]
        print(f"rendered {len(path)} frames ({path.width}x{path.height}, {path.fps:g} fps) to {out / name} "
              f"and {', '.join(videos)}")
        return written
    test = loaded.pipeline.datamanager.test
    if test is None or len(test.images) == 0:
        raise ConfigError(f"{loaded.config.data}: no test views to render")
    sweep = test.cameras.times is not None
    if sweep and not args.sweep_view < len(test.images):
        raise ConfigError(f"--sweep-view must be in [0, {len(test.images) - 1}], got {args.sweep_view}")
    written = render_test_views(loaded, out, options)
    if sweep:
        written += render_time_sweep(loaded, out, options, args.sweep_frames, args.sweep_view)
    print(f"rendered {len(test.images)} test views to {out}" +
          (f" and a {args.sweep_frames}-frame time sweep" if sweep else ""))
    return written


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(RenderArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
