"""Rendering of a trained run: test views to PNG and mp4, and a fixed-view sweep through time."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from darenerf_plugin.engine.evaluate import evaluate_images
from darenerf_plugin.engine.loading import LoadedRun
from darenerf_plugin.utils.io import atomic_write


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


def render_test_views(loaded: LoadedRun, out: Path, chunk: int, fps: int) -> list[Path]:
    """Every test view to ``out/test/<name>.png`` (+ ``_gt``) and ``out/test.mp4``."""
    names = loaded.pipeline.datamanager.test.image_names  # type: ignore[union-attr]
    frames: list[np.ndarray] = []
    written: list[Path] = []

    def save(i: int, pred: torch.Tensor, gt: torch.Tensor) -> None:
        stem = Path(names[i]).stem
        img = to_uint8(pred)
        write_png(out / "test" / f"{stem}.png", img)
        write_png(out / "test" / f"{stem}_gt.png", to_uint8(gt))
        frames.append(img)
        written.append(out / "test" / f"{stem}.png")

    evaluate_images(loaded.pipeline.model, loaded.pipeline.datamanager, None, (), chunk=chunk, on_image=save)
    write_video(out / "test.mp4", frames, fps)
    return written + [out / "test.mp4"]


@torch.no_grad()
def render_time_sweep(loaded: LoadedRun, out: Path, chunk: int, fps: int, frames: int, view: int = 0) -> list[Path]:
    """A fixed test camera rendered at ``frames`` times evenly spaced in [0, 1] (dynamic scenes)."""
    dm = loaded.pipeline.datamanager
    test = dm.test
    assert test is not None and test.cameras.times is not None
    cam = test.cameras[view]
    h, w = test.images.hw
    imgs = []
    for k, t in enumerate(torch.linspace(0, 1, frames).tolist()):
        cam_t = dataclasses.replace(cam, times=torch.tensor([t], dtype=torch.float32))
        batch = dm.rays_for_camera(cam_t, h, w, test)
        rgb = loaded.pipeline.model.render(batch, chunk=chunk)["rgb"].view(h, w, 3).cpu()
        img = to_uint8(rgb)
        write_png(out / "time_sweep" / f"t{k:04d}.png", img)
        imgs.append(img)
    write_video(out / "time_sweep.mp4", imgs, fps)
    return [out / "time_sweep.mp4"]
