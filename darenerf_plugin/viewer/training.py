"""The viewer beside a training run: a hook the trainer calls after each step.

Rendering happens in the training thread, between steps, so it never races the optimiser for the parameters and
never competes with a step for the CPU or GPU; it may take only a fixed share of the training time (a
:class:`DutyCycle`), which bounds how much it slows training (BENCHMARKS.md, "Viewer beside training").
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from typing import Any

from darenerf_plugin.viewer.scheduler import DutyCycle, duty_share_for
from darenerf_plugin.viewer.server import Viewer, ViewerConfig

MAX_SLOWDOWN = 0.10
"""Rendering may stretch training by at most this fraction."""
REFRESH_SECONDS = 2.0
"""While training, every view is rendered again after this many seconds (the model has moved on)."""


class TrainingViewer:
    """Serves the viewer for a :class:`~darenerf_plugin.engine.trainer.Trainer` and renders between its steps.

    Args:
        trainer: the trainer (its ``on_step`` is chained through this hook).
        config: server and rendering settings.
        max_slowdown: the fraction by which rendering may stretch training.
    """

    def __init__(self, trainer: Any, config: ViewerConfig, max_slowdown: float = MAX_SLOWDOWN):
        cfg = trainer.config
        self.trainer = trainer
        self.viewer = Viewer(trainer.model, trainer.datamanager, config, trainer.run_dir,
                             title=f"{cfg.method_name} · {cfg.data.name} · training", training=True)
        self.duty = DutyCycle(duty_share_for(max_slowdown))
        self.viewer.renderer.time_share = self.duty.share
        self._seen_seconds = trainer.train_seconds
        self._refreshed_at = time.monotonic()
        self._chained = trainer.on_step
        trainer.on_step = self.on_step
        self.viewer.training_status(trainer.step, cfg.max_steps, None, force=True)

    @property
    def url(self) -> str:
        return self.viewer.url

    def on_step(self, trainer: Any, step: int) -> None:
        if self._chained is not None:
            self._chained(trainer, step)
        r = self.viewer.renderer
        self.duty.earn(trainer.train_seconds - self._seen_seconds)
        self._seen_seconds = trainer.train_seconds
        r.model_changed()
        now = time.monotonic()
        if now - self._refreshed_at >= REFRESH_SECONDS:
            self._refreshed_at = now
            r.refresh()
        if self.duty.credit > 0:
            self.duty.spend(r.work(self.duty.credit))
        last = step >= trainer.config.max_steps
        self.viewer.training_status(step, trainer.config.max_steps, trainer.last_scalars, force=last)
        if self.viewer.paused.is_set():
            self._paused(trainer, step)

    def _paused(self, trainer: Any, step: int) -> None:
        """Hold the training loop while paused, rendering freely; SIGINT / SIGTERM still stop the run."""
        self.viewer.training_status(step, trainer.config.max_steps, trainer.last_scalars, force=True)
        self.viewer.renderer.time_share = 1.0  # while paused the renderer has the machine to itself
        while self.viewer.paused.is_set() and not trainer.stop_requested and not self.viewer.stopped.is_set():
            if self.viewer.renderer.work(0.05) == 0.0:
                time.sleep(0.05)
        self.viewer.renderer.time_share = self.duty.share
        self.viewer.training_status(step, trainer.config.max_steps, trainer.last_scalars, force=True)

    def linger(self) -> None:
        """After training: keep serving the trained run (rendering in its own thread) until Ctrl-C."""
        t = self.trainer
        self.viewer.training_status(t.step, t.config.max_steps, t.last_scalars, force=True)
        self.viewer.renderer.time_share = 1.0
        self.viewer.start_render_thread()
        print(f"[darenerf] training finished; the viewer stays at {self.url} (Ctrl-C to exit)", flush=True)
        try:
            while not self.viewer.stopped.is_set():
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass

    def close(self) -> None:
        self.viewer.stop()


@contextlib.contextmanager
def training_viewer(trainer: Any) -> Iterator[TrainingViewer]:
    """A :class:`TrainingViewer` on the run's ``--viewer-host`` / ``--viewer-port``, stopped cleanly however
    training ends."""
    cfg = trainer.config
    tv = TrainingViewer(trainer, ViewerConfig(host=cfg.viewer_host, port=cfg.viewer_port))
    print(f"[darenerf] viewer: {tv.url}", flush=True)
    try:
        yield tv
    finally:
        tv.close()
