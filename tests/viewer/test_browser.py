"""The viewer in a real browser: headless Chromium (Debian's chromium + chromium-driver, driven by Selenium) opens
the page of a freshly trained tiny run, the render shows, and it changes with the camera and with time."""

from __future__ import annotations

import io
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = next((p for p in map(shutil.which, ("chromium", "chromium-browser")) if p), None)
CHROMEDRIVER = shutil.which("chromedriver")
WINDOW = (1200, 800)
# the part of the canvas the test reads (fractions of the screenshot's rows and columns): clear of the control
# panel (top right), of notifications (top left) and of the axes gizmo (bottom left)
REGION = ((0.3, 0.85), (0.2, 0.6))


def _wait(what: str, cond, timeout: float, every: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = cond()
        if value is not None and value is not False:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", f"--window-size={WINDOW[0]},{WINDOW[1]}", "--hide-scrollbars"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    driver.set_page_load_timeout(60)
    driver.set_window_size(*WINDOW)
    return driver


def _shot(driver) -> np.ndarray:
    import imageio.v3 as iio

    img = iio.imread(io.BytesIO(driver.get_screenshot_as_png()))[..., :3]
    (r0, r1), (c0, c1) = REGION
    h, w = img.shape[:2]
    return img[int(r0 * h):int(r1 * h), int(c0 * w):int(c1 * w)].astype(np.float32)


def _not_blank(region: np.ndarray) -> bool:
    # a blank render area is one colour: the white background, or the empty page
    return float(region.std(axis=(0, 1)).max()) > 12.0 and float((np.abs(region - 255).max(-1) > 40).mean()) > 0.05


def _differs(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).mean())


@pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                    reason="no Chromium: the browser test needs Debian's chromium and chromium-driver "
                           "(scripts/setup_env.sh installs them where apt is available)")
def test_viewer_page_renders_and_follows_camera_and_time(tiny_run, tmp_path):
    pytest.importorskip("viser", reason="the viewer extra (viser) is not installed")
    pytest.importorskip("selenium", reason="selenium is not installed (test extra)")
    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.viewer.scheduler import ProgressiveConfig
    from darenerf_plugin.viewer.server import Viewer, ViewerConfig

    loaded = load_run(tiny_run, device="cpu")
    port = _free_port()
    cfg = ViewerConfig(port=port, progressive=ProgressiveConfig(max_resolution=96, settle_seconds=0.1))
    viewer = Viewer(loaded.pipeline.model, loaded.pipeline.datamanager, cfg, tiny_run, "browser test")
    assert viewer.url == f"http://127.0.0.1:{port}"
    viewer.start_render_thread()
    driver = None
    try:
        driver = _browser()
        driver.get(viewer.url)
        client = _wait("the page to connect", lambda: next(iter(viewer.server.get_clients().values()), None), 60)
        _wait("the first full-resolution render", lambda: viewer.renderer.last.get("level") == "full", 90)
        viewer.show_cameras.value = False  # frustums and box off: what the test reads is the render alone
        first = _wait("the render to show", lambda: (r := _shot(driver)) is not None and _not_blank(r) and r, 30)
        driver.save_screenshot(str(tmp_path / "first.png"))

        # a new camera through viser's server API (it moves the page's camera, which reports back)
        sent = viewer.renderer.images_sent
        pos = np.asarray(client.camera.position)
        with client.atomic():
            client.camera.position = viewer.centre + 1.3 * np.array([-(pos - viewer.centre)[1],
                                                                     (pos - viewer.centre)[0],
                                                                     (pos - viewer.centre)[2]])
            client.camera.look_at = viewer.centre
        _wait("a render of the new camera", lambda: viewer.renderer.images_sent > sent, 60)
        moved = _wait("the page to show the new camera",
                      lambda: (r := _shot(driver)) is not None and _differs(r, first) > 4.0 and r, 30)
        assert _not_blank(moved)

        # the time slider (the same handle the page's slider drives)
        sent = viewer.renderer.images_sent
        viewer.time_slider.value = 1.0
        _wait("a render at t = 1", lambda: viewer.renderer.images_sent > sent, 60)
        later = _wait("the page to show t = 1",
                      lambda: (r := _shot(driver)) is not None and _differs(r, moved) > 4.0 and r, 30)
        assert _not_blank(later)
        viewer.show_cameras.value = True
        time.sleep(0.5)
        driver.save_screenshot(str(tmp_path / "with_cameras.png"))
        if os.environ.get("DARENERF_VIEWER_SHOTS"):
            shutil.copytree(tmp_path, os.environ["DARENERF_VIEWER_SHOTS"], dirs_exist_ok=True)
    finally:
        if driver is not None:
            driver.quit()
        t0 = time.monotonic()
        viewer.stop(timeout=10)
        stop_seconds = time.monotonic() - t0
    assert viewer._render_thread is not None and not viewer._render_thread.is_alive()
    assert stop_seconds < 15
    with socket.socket() as s:  # the port is released
        assert s.connect_ex(("127.0.0.1", port)) != 0
