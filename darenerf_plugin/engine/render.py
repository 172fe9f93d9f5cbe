"""Rendering of a trained run: test views, a fixed-view sweep through time, and camera paths, each to PNG frames and
mp4, with the outputs asked for (rgb, depth, accumulation; see :mod:`darenerf_plugin.engine.outputs`)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import torch

from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.image_files import MAX_PIXELS
from darenerf_plugin.engine import outputs as O
from darenerf_plugin.engine.camera_paths import CameraPath
from darenerf_plugin.engine.evaluate import evaluate_images
from darenerf_plugin.engine.loading import LoadedRun
from darenerf_plugin.utils.diskspace import human
from darenerf_plugin.utils.io import atomic_write
from darenerf_plugin.utils.progress import track

RENDER_BYTES_PER_PIXEL = 600
"""Host memory a rendered frame takes per pixel, beyond the ray chunks' fixed working set: every ray of the frame
is made at once (each with its camera's pose and intrinsics, pixel indices, origin, direction and their
temporaries), and its outputs are gathered and converted to images. A lower bound, not a budget: the rays and the
render alone took 140-320 bytes per pixel (700x700 and 1000x1000 frames of the demo's DaReNeRF run), the whole
darenerf-render process 1.9-3.6 kB per pixel more of peak memory per extra pixel (BENCHMARKS.md, "Render size
against memory"). A frame this refuses cannot fit; one it lets through may still fail, and then stops with the
one-line out-of-memory error."""


def physical_memory() -> int | None:
    """Bytes of memory the machine has (None where the system does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def render_size_problem(width: int, height: int, memory: int | None) -> str | None:
    """Why frames of ``width`` x ``height`` cannot be rendered (None: they can), judged before anything is
    allocated: an allocation of many GB fails with a traceback after the earlier frames are written, or grows
    until the machine runs out of memory."""
    if width < 1 or height < 1:
        return f"the render size must be positive, got {width}x{height}"
    pixels = width * height
    if pixels > MAX_PIXELS:  # the largest image darenerf reads: no frame larger than that is ever meant
        return f"{width}x{height} is {pixels} pixels per frame, over the {MAX_PIXELS} a frame may have"
    need = pixels * RENDER_BYTES_PER_PIXEL
    if memory is not None and need > 0.8 * memory:
        return (f"{width}x{height} frames need about {human(need)} of memory each but the machine has "
                f"{human(memory)}")
    return None


def to_uint8(img: torch.Tensor) -> np.ndarray:
    return (img.clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> None:
    """H.264 mp4 (yuv420p needs even sizes: odd frames are padded by one edge row/column)."""
    import imageio

    h, w = frames[0].shape[:2]
    ph, pw = h % 2, w % 2
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    try:
        with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=8, macro_block_size=1,
                                ffmpeg_log_level="error") as writer:
            for f in frames:
                if ph or pw:
                    f = np.pad(f, ((0, ph), (0, pw), (0, 0)), mode="edge")
                writer.append_data(f)
        tmp.replace(path)
    except BaseException:  # interrupted or failed: no half-written video is left behind
        tmp.unlink(missing_ok=True)
        raise


def write_png(path: Path, img: np.ndarray) -> None:
    import imageio.v3 as iio

    atomic_write(path, lambda fh: iio.imwrite(fh, img, extension=".png"))  # never a torn PNG on interruption


class VideoWriter:
    """H.264 mp4 written frame by frame (nothing held in memory); renamed into place when closed."""

    def __init__(self, path: Path, fps: float):
        self.path, self.fps = path, fps
        self._writer = None
        self._tmp = path.with_name(f".{path.name}.tmp.mp4")

    def add(self, frame: np.ndarray) -> None:
        import imageio

        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = imageio.get_writer(self._tmp, fps=self.fps, codec="libx264", quality=8,
                                              macro_block_size=1, ffmpeg_log_level="error")
        h, w = frame.shape[:2]
        if h % 2 or w % 2:  # yuv420p needs even sizes: pad by one edge row/column
            frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        self._writer.append_data(frame)

    def close(self) -> Path | None:
        if self._writer is None:
            return None
        self._writer.close()
        self._tmp.replace(self.path)
        return self.path

    def abort(self) -> None:
        """Interrupted or failed: the half-written video is removed, never renamed into place."""
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._tmp.unlink(missing_ok=True)


@dataclasses.dataclass
class RenderOptions:
    """What each rendered frame produces."""

    outputs: tuple[str, ...] = ("rgb",)
    depth_format: O.DepthFormat = "npy"
    depth_png_scale: float = 1000.0
    chunk: int = -1
    fps: float = 10.0


class FrameWriter:
    """Writes the frames of one sequence: ``<folder>/<stem>.png`` (rgb, with ``<stem>_gt.png`` where a ground truth
    exists), ``<folder>/depth/<stem>.png`` (turbo) + ``<folder>/depth_raw/<stem>.npy|png``,
    ``<folder>/accumulation/<stem>.png``, and one video per output: ``<name>.mp4``, ``<name>_depth.mp4``,
    ``<name>_accumulation.mp4``."""

    def __init__(self, out: Path, name: str, options: RenderOptions):
        self.folder = out / name
        self.options = options
        self.videos = {k: VideoWriter(out / (f"{name}.mp4" if k == "rgb" else f"{name}_{k}.mp4"), options.fps)
                       for k in options.outputs}
        self.depth_range: tuple[float, float] | None = None
        self.written: list[Path] = []

    def add(self, stem: str, result: dict[str, torch.Tensor], gt: torch.Tensor | None = None) -> None:
        opts = self.options
        if "rgb" in opts.outputs:
            img = to_uint8(result["rgb"])
            write_png(self.folder / f"{stem}.png", img)
            self.written.append(self.folder / f"{stem}.png")
            if gt is not None:
                write_png(self.folder / f"{stem}_gt.png", to_uint8(gt))
            self.videos["rgb"].add(img)
        if "depth" in opts.outputs:
            depth, acc = result["depth"].numpy(), result["accumulation"].numpy()
            if self.depth_range is None:
                self.depth_range = O.depth_range(depth, acc)
            img = O.turbo(depth, *self.depth_range)
            write_png(self.folder / "depth" / f"{stem}.png", img)
            self.written.append(O.save_raw_depth(self.folder / "depth_raw" / stem, depth, opts.depth_format,
                                                 opts.depth_png_scale))
            self.videos["depth"].add(img)
        if "accumulation" in opts.outputs:
            img = O.grey(result["accumulation"].numpy())
            write_png(self.folder / "accumulation" / f"{stem}.png", img)
            self.videos["accumulation"].add(img)

    def close(self) -> list[Path]:
        videos = [v.close() for v in self.videos.values()]
        return self.written + [v for v in videos if v is not None]

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:  # a signal or an error mid-sequence: no torn video is left (the PNGs are atomic)
            for v in self.videos.values():
                v.abort()


def frame_outputs(loaded: LoadedRun, out: dict[str, torch.Tensor], h: int, w: int) -> dict[str, torch.Tensor]:
    """The renderer's flat outputs as images on the CPU: rgb (H, W, 3), depth and accumulation (H, W)."""
    ndc = loaded.pipeline.datamanager.plan.ndc
    return {"rgb": out["rgb"].view(h, w, 3).clamp(0, 1).cpu(),
            "accumulation": out["accumulation"].view(h, w).cpu(),
            "depth": O.expected_depth(out["depth"], out["accumulation"], ndc).view(h, w).cpu()}


def render_test_views(loaded: LoadedRun, out: Path, options: RenderOptions) -> list[Path]:
    """Every test view to ``out/test/`` (prediction and ground truth) and ``out/test*.mp4``, each rendered once
    through the evaluation path."""
    dm = loaded.pipeline.datamanager
    names = dm.test.image_names  # type: ignore[union-attr]
    h, w = dm.test.images.hw  # type: ignore[union-attr]
    with FrameWriter(out, "test", options) as writer:

        def save(i: int, outputs: dict[str, torch.Tensor], gt: torch.Tensor) -> None:
            writer.add(Path(names[i]).stem, frame_outputs(loaded, outputs, h, w), gt)

        evaluate_images(loaded.pipeline.model, dm, None, (), chunk=options.chunk, on_outputs=save,
                        progress="render test views")
        return writer.close()


@torch.no_grad()
def render_time_sweep(loaded: LoadedRun, out: Path, options: RenderOptions, frames: int, view: int = 0
                      ) -> list[Path]:
    """A fixed test camera rendered at ``frames`` times evenly spaced in [0, 1] (dynamic scenes)."""
    dm = loaded.pipeline.datamanager
    test = dm.test
    assert test is not None and test.cameras.times is not None
    cam = test.cameras[view]
    h, w = test.images.hw
    with FrameWriter(out, "time_sweep", options) as writer:
        for k, t in enumerate(track(torch.linspace(0, 1, frames).tolist(), "render time sweep")):
            cam_t = dataclasses.replace(cam, times=torch.tensor([t], dtype=torch.float32))
            batch = dm.rays_for_camera(cam_t, h, w, test)
            writer.add(f"t{k:04d}",
                       frame_outputs(loaded, loaded.pipeline.model.render(batch, chunk=options.chunk), h, w))
        return writer.close()


def path_times(path: CameraPath, mode: str, fixed: float) -> np.ndarray:
    """Times of a path's frames: auto = the path's own (camera-path render_time) or else a sweep; sweep = evenly
    from 0 to 1; fixed = ``fixed`` everywhere."""
    n = len(path)
    if mode == "fixed":
        return np.full(n, fixed)
    if mode == "auto" and path.times is not None:
        return path.times
    return np.linspace(0.0, 1.0, n)


@torch.no_grad()
def render_camera_path(loaded: LoadedRun, path: CameraPath, out: Path, name: str, options: RenderOptions,
                       time_mode: str = "auto", fixed_time: float = 0.0) -> list[Path]:
    """Render every camera of ``path`` to ``out/<name>/<frame>.png`` and ``out/<name>.mp4``.

    Rays follow the run's conventions (NDC with the training focal and size for NDC scenes); dynamic scenes get the
    times of :func:`path_times`, static ones none.
    """
    dm = loaded.pipeline.datamanager
    data = dm.train
    times = path_times(path, time_mode, fixed_time) if data.cameras.times is not None else None
    h, w = path.height, path.width
    with FrameWriter(out, name, options) as writer:
        for i in track(range(len(path)), f"render {name}"):
            cam = Cameras(
                c2w=torch.from_numpy(path.c2w[i : i + 1]).float(),
                fx=torch.tensor([path.fx[i]], dtype=torch.float32), fy=torch.tensor([path.fy[i]], dtype=torch.float32),
                cx=torch.tensor([path.cx[i]], dtype=torch.float32), cy=torch.tensor([path.cy[i]], dtype=torch.float32),
                width=torch.tensor([w]), height=torch.tensor([h]),
                times=None if times is None else torch.tensor([times[i]], dtype=torch.float32))
            batch = dm.rays_for_camera(cam, h, w, data)
            writer.add(f"{i:05d}", frame_outputs(loaded, loaded.pipeline.model.render(batch, chunk=options.chunk), h, w))
        return writer.close()
