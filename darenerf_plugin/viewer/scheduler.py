"""What to render next, how big, and for how long: progressive refinement per browser view, the measured render
speed, and the share of training time that rendering may take."""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from darenerf_plugin.viewer.render_job import RenderJob, ViewRequest, image_size

PREVIEW, FULL = 0, 1


@dataclasses.dataclass
class ProgressiveConfig:
    """Progressive rendering: a coarse image while the camera moves, the full one once it rests."""

    preview_seconds: float = 0.15
    """Render time of the coarse image shown while the camera moves (its size follows the measured speed)."""
    settle_seconds: float = 0.3
    """How long the camera must rest before the full-resolution image is rendered."""
    max_resolution: int = 512
    """Long side of the full-resolution image (at most the browser canvas's)."""
    full_seconds: float = 8.0
    """Wall time the full-resolution image may take at the measured speed (it is made smaller to fit)."""
    min_chunk: int = 256
    """Fewest rays rendered in one go."""
    max_chunk: int = 16384
    """Most rays rendered in one go (memory)."""


class RenderSpeed:
    """Rays per second of the viewer's renders: an exponential moving average over chunks."""

    def __init__(self, initial: float = 20000.0, smoothing: float = 0.3):
        self.rays_per_sec = initial
        self.smoothing = smoothing
        self.measured = False

    def update(self, rays: int, seconds: float) -> None:
        if seconds <= 0 or rays <= 0:
            return
        rate = rays / seconds
        self.rays_per_sec = rate if not self.measured else (1 - self.smoothing) * self.rays_per_sec + self.smoothing * rate
        self.measured = True


class DutyCycle:
    """Render time allowed beside training: ``share`` of the training time (0.04: 4 %; see :func:`duty_share_for`
    for how it relates to the slowdown of a step). Unused allowance is kept up to ``cap`` seconds (a burst of that
    length at most); a chunk that overruns is paid back from later allowance."""

    def __init__(self, share: float, cap: float = 0.5):
        if not 0 <= share < 1:
            raise ValueError(f"render share must be in [0, 1), got {share}")
        self.share, self.cap = share, cap
        self.credit = 0.0

    def earn(self, train_seconds: float) -> None:
        self.credit = min(self.credit + self.share * train_seconds, self.cap)

    def spend(self, seconds: float) -> None:
        self.credit -= seconds


@dataclasses.dataclass
class _View:
    request: ViewRequest | None = None
    version: int = 0
    changed_at: float = 0.0
    shown_version: int = -1
    shown_level: int = -1
    canvas: tuple[int, int] = (480, 640)  # (height, width) of the browser's canvas


class ViewRenderer:
    """Renders what each browser view asks for, in chunks, within the time budgets it is given.

    Args:
        model: the model.
        datamanager: makes the rays (the run's ray conventions).
        dynamic: the scene has times.
        send: called with ``(view_id, image uint8 (H, W, 3), job)`` for each finished image.
        config: progressive rendering settings.
    """

    def __init__(self, model: Any, datamanager: Any, dynamic: bool,
                 send: Callable[[Any, np.ndarray, RenderJob], None], config: ProgressiveConfig | None = None):
        self.model = model
        self.datamanager = datamanager
        self.dynamic = dynamic
        self.send = send
        self.config = config or ProgressiveConfig()
        self.speed = RenderSpeed()
        self.lock = threading.Lock()
        self.wake = threading.Condition(self.lock)
        self.views: dict[Any, _View] = {}
        # the fraction of wall time rendering gets: 1 in a render thread of its own, the duty share beside
        # training; image sizes are planned in wall time (speed x share x seconds)
        self.time_share = 1.0
        self.job: RenderJob | None = None
        self._state: Any = None
        self._state_valid = False
        self.images_sent = 0
        self.render_seconds = 0.0
        self.last: dict[str, Any] = {}

    # ------------------------------------------------------------------ views (called from the server's threads)
    def set_view(self, view_id: Any, request: ViewRequest, canvas: tuple[int, int] | None = None) -> None:
        with self.lock:
            v = self.views.setdefault(view_id, _View())
            v.request = request
            if canvas is not None:
                v.canvas = canvas
            v.version += 1
            v.changed_at = time.monotonic()
            self.wake.notify_all()

    def remove_view(self, view_id: Any) -> None:
        with self.lock:
            self.views.pop(view_id, None)

    def refresh(self) -> None:
        """The model changed (training): render every view again at full resolution, keeping what is shown."""
        with self.lock:
            for v in self.views.values():
                if v.shown_version == v.version:
                    v.shown_level = PREVIEW
            self.wake.notify_all()

    def model_changed(self) -> None:
        """Parameters were updated: what was prepared from them (e.g. decoded planes) must be prepared again."""
        self._state_valid = False

    # ------------------------------------------------------------------ scheduling
    def _sizes(self, v: _View) -> tuple[tuple[int, int], tuple[int, int]]:
        assert v.request is not None
        ch, cw = v.canvas
        full_side = max(16, min(self.config.max_resolution, max(ch, cw)))
        rate = self.speed.rays_per_sec * self.time_share
        full = image_size(v.request.aspect, rate * self.config.full_seconds, full_side)
        preview = image_size(v.request.aspect, rate * self.config.preview_seconds, full_side)
        return preview, full

    def _next_job(self, now: float) -> RenderJob | None:
        """The job to work on: the current one unless its view moved on (a coarse image is finished all the same,
        so a camera that never rests still sees one now and then); else the most urgent view's."""
        with self.lock:
            if self.job is not None:
                vid, version, level = self.job.key
                v = self.views.get(vid)
                if v is not None and (v.version == version or level == PREVIEW):
                    return self.job
                self.job = None  # the camera moved on: drop the half-rendered full image
            best = None
            for vid, v in self.views.items():
                if v.request is None:
                    continue
                if v.shown_version != v.version:
                    level = PREVIEW
                elif v.shown_level == PREVIEW and now - v.changed_at >= self.config.settle_seconds:
                    level = FULL
                else:
                    continue
                rank = (level, v.changed_at)
                if best is None or rank < best[0]:
                    best = (rank, vid, v, level)
            if best is None:
                return None
            _, vid, v, level = best
            preview, full = self._sizes(v)
            if level == PREVIEW and preview[0] * preview[1] * 2 >= full[0] * full[1]:
                level = FULL  # fast enough to render the full image straight away
            h, w = preview if level == PREVIEW else full
            req, version = v.request, v.version
        self.job = RenderJob(self.model, self.datamanager, req, h, w, self.dynamic, key=(vid, version, level))
        return self.job

    def pending(self) -> bool:
        return self._next_job(time.monotonic()) is not None

    def settle_delay(self) -> float | None:
        """Seconds until a resting view becomes due for its full-resolution render (None: none waits)."""
        now = time.monotonic()
        with self.lock:
            waits = [v.changed_at + self.config.settle_seconds - now for v in self.views.values()
                     if v.request is not None and v.shown_version == v.version and v.shown_level == PREVIEW]
        return max(0.0, min(waits)) if waits else None

    # ------------------------------------------------------------------ work
    def work(self, budget: float) -> float:
        """Render for about ``budget`` seconds (at least one chunk when work is due); returns the seconds spent."""
        t0 = time.perf_counter()
        rendered = False
        while True:
            left = budget - (time.perf_counter() - t0)
            if left <= 0 and rendered:
                break
            job = self._next_job(time.monotonic())
            if job is None:
                break
            rendered = True
            if not self._state_valid:
                # decoded without gradients, once per parameter version: the chunks of every job share it (and the
                # plane tables the field keeps in it)
                with torch.no_grad():
                    self._state = self.model.render_state() if hasattr(self.model, "render_state") else None
                self._state_valid = True
                left = budget - (time.perf_counter() - t0)
            n = int(min(max(left * self.speed.rays_per_sec, self.config.min_chunk), self.config.max_chunk))
            t = time.perf_counter()
            before = job.done_rays
            job.step(n, self._state)
            if job.batch.origins.device.type == "cuda":
                torch.cuda.synchronize()
            dt = time.perf_counter() - t
            self.speed.update(job.done_rays - before, dt)  # the rays rendered (the job's last chunk may be short)
            if job.finished:
                self._finish(job)
        spent = time.perf_counter() - t0 if rendered else 0.0
        self.render_seconds += spent
        return spent

    def _finish(self, job: RenderJob) -> None:
        vid, version, level = job.key
        img = job.image()
        with self.lock:
            self.job = None
            v = self.views.get(vid)
            if v is None:
                return
            if v.version == version:
                v.shown_version, v.shown_level = version, level
            # else: a coarse image of a camera that has moved on since; shown, and the newest view is still due
        self.send(vid, img, job)
        self.images_sent += 1
        self.last = {"view": vid, "level": "full" if level == FULL else "preview", "height": job.height,
                     "width": job.width, "rays_per_sec": self.speed.rays_per_sec}

    def serve(self, stop: threading.Event, slice_seconds: float = 0.05) -> None:
        """Render whenever something is due until ``stop`` is set (the viewer's render thread)."""
        while not stop.is_set():
            if self.work(slice_seconds) == 0.0:
                delay = self.settle_delay()
                with self.lock:
                    self.wake.wait(timeout=min(delay if delay is not None else 0.25, 0.25))


def duty_share_for(max_slowdown: float) -> float:
    """The render share that keeps the stretch of a training step under ``max_slowdown``: 40 % of it. The viewer's
    hook costs more wall time than its chunks' render time (the planes prepared again after each step, JPEG
    encoding of finished images, the viser messages): measured in BENCHMARKS.md, "The viewer beside training", a
    4 % share gave a hook of 17-23 ms per ~500 ms step (render time 1.4-2.0 %) and steps stretched by 3-6 %, so
    the render time gets well under half the allowance."""
    return max(0.0, min(0.4 * max_slowdown, 0.9))
