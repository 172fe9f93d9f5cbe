"""``darenerf-view --run DIR [--port P]``: fly through a trained run in the browser."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import tyro

from darenerf_plugin.cli.common import cli_errors, run_dir_arg
from darenerf_plugin.configs.checks import at_least, check_config, port

PROG = "darenerf-view"


@dataclasses.dataclass
class ViewArgs:
    """Serve a trained run in the web viewer (viser): the scene box, the training (blue) and test (orange) cameras
    with their images, the render from the browser's camera (coarse while it moves, full resolution once it
    rests), rgb / depth / accumulation, a time slider and play for dynamic scenes, and camera paths saved in
    nerfstudio's format for ``darenerf-render --path``. Needs the viewer extra: ``pip install 'darenerf[viewer]'``."""

    run: Path
    """The run folder."""
    data: Path | None = None
    """The dataset folder, when it has moved since training (default: the folder recorded in the run's
    config.json; the checkpoint is still checked against that config)."""
    port: int = 7007
    """Port of the page and its websocket."""
    host: str = "127.0.0.1"
    """Address to bind (127.0.0.1: this machine only; 0.0.0.0: every interface, e.g. behind an SSH tunnel)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """Where to render."""
    max_resolution: int = 512
    """Long side of the full-resolution render (also a slider in the page)."""
    preview_seconds: float = 0.15
    """Render time of the coarse image shown while the camera moves (its size follows the measured speed)."""

    def problems(self) -> Iterator[tuple[str, str]]:
        yield from port("port", self.port)
        yield from at_least("max_resolution", self.max_resolution, 16)
        if self.preview_seconds <= 0:
            yield "preview_seconds", f"must be > 0, got {self.preview_seconds}"


def build_viewer(args: ViewArgs):
    """Load the run and start its viewer (rendering in a thread of its own)."""
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.viewer.scheduler import ProgressiveConfig
    from darenerf_plugin.viewer.server import Viewer, ViewerConfig, import_viser

    check_config(args)  # before the server's thread starts: a port it cannot bind would fail there, unseen
    import_viser()  # a missing extra fails before the run is loaded
    run = run_dir_arg(args.run)
    loaded = load_run(run, device=args.device, data=args.data)
    cfg = ViewerConfig(host=args.host, port=args.port,
                       progressive=ProgressiveConfig(max_resolution=args.max_resolution,
                                                     preview_seconds=args.preview_seconds))
    title = f"{loaded.config.method_name} · {loaded.config.data.name} · step {loaded.step}"
    viewer = Viewer(loaded.pipeline.model, loaded.pipeline.datamanager, cfg, run, title)
    viewer.start_render_thread()
    return viewer


def main(args: ViewArgs) -> None:
    viewer = build_viewer(args)
    print(f"[darenerf] viewer: {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        while not viewer.stopped.is_set():
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()


def entrypoint() -> None:
    with cli_errors(PROG):
        main(tyro.cli(ViewArgs, prog=PROG))


if __name__ == "__main__":
    entrypoint()
