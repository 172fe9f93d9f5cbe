"""Progressive rendering and its budgets, on a stand-in model whose image is a known function of the rays."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from torch import nn

from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.data.datamanager import DataManager
from darenerf_plugin.models.base import Model
from darenerf_plugin.viewer.render_job import ViewRequest, colorize, image_size
from darenerf_plugin.viewer.scheduler import DutyCycle, ProgressiveConfig, RenderSpeed, ViewRenderer


class _Data:
    dynamic = True


class _DataManager(DataManager):
    """Subclasses the real one (the viewer's annotations are checked by the suite's type-check hook)."""

    train = _Data()

    def __init__(self):  # no config, no data: only rays_for_camera is used
        pass

    def rays_for_camera(self, cams, h, w, data):
        n = h * w
        o = cams.c2w[0, :3, 3].expand(n, 3).clone()
        d = torch.linspace(0, 1, n)[:, None].expand(n, 3).clone()
        return RayBatch(o, d, cams.times.expand(n).clone() if cams.times is not None else None)


class _Model(Model):
    """rgb = (time, origin x, ray index fraction); records the size of every chunk it renders."""

    def __init__(self):
        nn.Module.__init__(self)  # no config / context: only the rendering entry points are used
        self.chunks: list[int] = []
        self.prepared = 0

    def render_state(self):
        assert not torch.is_grad_enabled()  # the viewer decodes without gradients
        self.prepared += 1
        return ("state", [])

    def forward(self, batch, jitter=True, state=None):
        assert not jitter and state == ("state", [])
        n = len(batch)
        self.chunks.append(n)
        t = batch.times if batch.times is not None else torch.zeros(n)
        rgb = torch.stack([t, batch.origins[:, 0].clamp(0, 1), batch.dirs[:, 0]], -1)
        return {"rgb": rgb, "accumulation": torch.ones(n), "depth": batch.dirs[:, 0] + 1}

    def param_groups(self):
        return {}

    def losses(self, outputs, batch, lr_scale):
        return {}


def _req(x: float = 0.0, t: float = 0.0, aspect: float = 2.0) -> ViewRequest:
    c2w = np.eye(4)
    c2w[0, 3] = x
    return ViewRequest(c2w=c2w, fov=math.radians(60), aspect=aspect, time=t)


def _renderer(**cfg):
    sent = []
    r = ViewRenderer(_Model(), _DataManager(), True, lambda vid, img, job: sent.append((vid, img, job)),
                     ProgressiveConfig(**cfg))
    return r, sent


def test_image_size_keeps_aspect_and_pixel_count():
    assert image_size(2.0, 800, 512) == (20, 40)
    assert image_size(2.0, float("inf"), 64) == (32, 64)
    assert image_size(0.5, float("inf"), 64) == (64, 32)
    assert image_size(1.0, 4, 512) == (16, 16)  # never below the smallest side


def test_preview_sized_by_measured_speed_then_full_image_once_the_camera_rests():
    r, sent = _renderer(preview_seconds=0.1, settle_seconds=0.0, max_resolution=64)
    r.speed.rays_per_sec, r.speed.measured = 8000.0, True  # 800 rays in 0.1 s -> 20 x 40 at aspect 2
    r.set_view("a", _req(t=0.25), canvas=(300, 600))
    while r.pending():
        r.work(10.0)
    assert [img.shape for _, img, _ in sent] == [(20, 40, 3), (32, 64, 3)]
    full = sent[-1][1]
    assert np.all(full[..., 0] == round(0.25 * 255))  # the request's time reached the model
    assert full[0, 0, 2] == 0 and full[-1, -1, 2] == 255  # rays in raster order
    assert r.model.prepared == 1  # the prepared state is shared by every chunk until the model changes


def test_full_image_waits_for_the_camera_to_rest():
    r, sent = _renderer(settle_seconds=30.0, max_resolution=256)
    r.speed.rays_per_sec, r.speed.measured = 1000.0, True
    r.set_view("a", _req())
    r.work(10.0)
    assert len(sent) == 1 and not r.pending()
    assert r.settle_delay() == pytest.approx(30.0, abs=1.0)


def test_a_moving_camera_drops_the_half_rendered_image():
    r, sent = _renderer(settle_seconds=0.0, max_resolution=256, min_chunk=64, max_chunk=64)
    r.speed.rays_per_sec, r.speed.measured = 1e9, True  # the preview would be full-size: straight to full
    r.set_view("a", _req(x=0.2))
    r.work(0.0 + 1e-9)  # one chunk of the full image
    assert r.job is not None and 0 < r.job.done_rays < r.job.total_rays and not sent
    r.set_view("a", _req(x=0.8))
    while r.pending():
        r.work(10.0)
    assert len(sent) == 1 and np.all(sent[0][1][..., 1] == round(0.8 * 255))


def test_refresh_renders_again_after_the_model_changed():
    r, sent = _renderer(settle_seconds=0.0, max_resolution=32)
    r.set_view("a", _req())
    while r.pending():
        r.work(10.0)
    n = len(sent)
    r.model_changed()
    r.refresh()
    while r.pending():
        r.work(10.0)
    assert len(sent) == n + 1 and sent[-1][1].shape == sent[n - 1][1].shape and r.model.prepared == 2


def test_chunks_follow_the_budget_and_the_measured_speed():
    speed = RenderSpeed(initial=100.0, smoothing=0.5)
    speed.update(1000, 1.0)
    assert speed.rays_per_sec == 1000.0  # the first measurement replaces the guess
    speed.update(3000, 1.0)
    assert speed.rays_per_sec == 2000.0
    # the full image straight away (the preview would be as large), 512 x 256 rays
    r, _ = _renderer(settle_seconds=0.0, max_resolution=512, preview_seconds=100.0, full_seconds=1000.0,
                     min_chunk=16, max_chunk=100000)
    r.speed.rays_per_sec, r.speed.measured, r.speed.smoothing = 1000.0, True, 0.0
    r.set_view("a", _req())
    r.work(10.0)
    # the first chunk is what is left of 10 s at 1000 rays/s once the job's rays are made (allowing a 1 s stall)
    assert 9000 <= r.model.chunks[0] <= 10000 and sum(r.model.chunks) == 512 * 256


def test_duty_cycle_bounds_render_time_by_the_share_of_training():
    d = DutyCycle(0.08, cap=0.5)
    d.earn(1.0)
    assert d.credit == pytest.approx(0.08)
    d.spend(0.2)  # an overrunning chunk is paid back from later allowance
    assert d.credit == pytest.approx(-0.12)
    d.earn(100.0)
    assert d.credit == 0.5  # idle allowance is capped
    with pytest.raises(ValueError):
        DutyCycle(1.0)


def test_colorize_outputs():
    n = 4
    out = {"rgb": torch.tensor([[0.0, 0.5, 1.0]] * n), "accumulation": torch.tensor([1.0, 0.5, 0.0, 1.0]),
           "depth": torch.tensor([1.0, 1.0, 0.0, 3.0])}
    acc = colorize(out, "accumulation", 2, 2)
    assert acc[..., 0].tolist() == [[255, 128], [0, 255]] and np.all(acc[..., 0] == acc[..., 2])
    depth = colorize(out, "depth", 2, 2)
    assert depth[1, 0].tolist() == [0, 0, 0]  # no opacity: no depth
    # depth / accumulation = 1, 2, 3: the nearest and farthest ends of the turbo map, the middle between
    from matplotlib import colormaps

    turbo = (colormaps["turbo"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)
    assert depth[0, 0].tolist() == turbo[0].tolist() and depth[1, 1].tolist() == turbo[255].tolist()
    assert colorize(out, "rgb", 2, 2)[0, 0].tolist() == [0, 128, 255]


def test_serve_thread_renders_and_stops():
    import threading

    r, sent = _renderer(settle_seconds=0.0, max_resolution=32)
    stop = threading.Event()
    th = threading.Thread(target=r.serve, args=(stop,), daemon=True)
    th.start()
    r.set_view("a", _req())
    end = time.monotonic() + 10
    while not (sent and sent[-1][2].key[2] == 1) and time.monotonic() < end:  # until the full image is sent
        time.sleep(0.01)
    stop.set()
    with r.lock:
        r.wake.notify_all()
    th.join(5)
    assert sent and sent[-1][1].shape == (16, 32, 3) and not th.is_alive()


def test_a_camera_that_never_rests_still_gets_coarse_images():
    r, sent = _renderer(preview_seconds=0.1, settle_seconds=30.0, max_resolution=256, min_chunk=16, max_chunk=16)
    r.speed.rays_per_sec, r.speed.measured = 4000.0, True  # 400-ray preview, 16 rays per work() call
    r.speed.smoothing = 0.0
    for k in range(60):  # the camera moves before every slice of work
        r.set_view("a", _req(x=k / 100))
        r.work(1e-9)
    assert len(sent) >= 2  # coarse images kept coming, each finished although its camera had moved on
    assert all(img.shape[0] * img.shape[1] <= 420 for _, img, _ in sent)


def test_image_sizes_follow_the_share_of_time_rendering_gets():
    r, _ = _renderer(preview_seconds=0.1, full_seconds=1.0, max_resolution=4096)
    r.speed.rays_per_sec, r.speed.measured = 20000.0, True
    r.set_view("a", _req(aspect=1.0), canvas=(4096, 4096))
    view = r.views["a"]
    assert r._sizes(view) == ((45, 45), (141, 141))  # 2000 and 20000 pixels
    r.time_share = 0.08  # beside training: the same wall time buys 8 % of the rays
    assert r._sizes(view) == ((16, 16), (40, 40))


def test_speed_counts_the_rays_rendered_not_asked_for():
    r, _ = _renderer(settle_seconds=0.0, max_resolution=16, preview_seconds=100.0, min_chunk=16, max_chunk=10**6)
    r.speed.rays_per_sec, r.speed.measured, r.speed.smoothing = 1000.0, True, 1.0
    r.set_view("a", _req(aspect=1.0))
    r.model.forward = lambda batch, jitter=True, state=None: (time.sleep(0.05), {  # 256 rays in 0.05 s
        "rgb": torch.zeros(len(batch), 3), "accumulation": torch.ones(len(batch)), "depth": torch.ones(len(batch))})[1]
    r.work(5.0)  # asks for ~5000 rays, the 16 x 16 image has 256
    assert r.speed.rays_per_sec < 256 / 0.05 * 1.01
