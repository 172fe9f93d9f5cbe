"""``darenerf-render --run DIR [--output DIR]``: render the test views (PNG + mp4) and, for dynamic scenes, a
fixed-view sweep through time."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.cli.common import cli_errors, run_dir_arg

PROG = "darenerf-render"


@dataclasses.dataclass
class RenderArgs:
    """Render a trained run: every test view to PNG (with its ground truth) and an mp4 of them; for a dynamic
    scene also a sweep through time seen from one fixed test camera."""

    run: Path
    """The run folder."""
    output: Path | None = None
    """Output folder (default: <run>/renders)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to render."""
    chunk: int = 8192
    """Rays per rendering chunk."""
    fps: int = 10
    """Frame rate of the videos."""
    sweep_frames: int = 60
    """Frames of the time sweep (dynamic scenes)."""
    sweep_view: int = 0
    """Index of the test camera the time sweep is seen from."""


def main(args: RenderArgs) -> list[Path]:
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.engine.render import render_test_views, render_time_sweep
    from darenerf_plugin.errors import ConfigError

    run = run_dir_arg(args.run)
    loaded = load_run(run, device=args.device)
    out = args.output or run / "renders"
    test = loaded.pipeline.datamanager.test
    if test is None or len(test.images) == 0:
        raise ConfigError(f"{loaded.config.data}: no test views to render")
    written = render_test_views(loaded, out, args.chunk, args.fps)
    if test.cameras.times is not None:
        if not 0 <= args.sweep_view < len(test.images):
            raise ConfigError(f"--sweep-view must be in [0, {len(test.images) - 1}], got {args.sweep_view}")
        written += render_time_sweep(loaded, out, args.chunk, args.fps, args.sweep_frames, args.sweep_view)
    print(f"rendered {len(test.images)} test views to {out}" +
          (f" and a {args.sweep_frames}-frame time sweep" if test.cameras.times is not None else ""))
    return written


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(RenderArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
