"""The viewer beside training (render budget, status, pause / resume) and the darenerf-view command."""

from __future__ import annotations

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.launch import build_config

pytest.importorskip("viser", reason="the viewer extra (viser) is not installed")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_viewer_flags_parse_and_are_free_on_resume(dynamic_scene, tmp_path):
    cfg = build_config("hexplane", ["--data", str(dynamic_scene), "--viewer", "--viewer-port", "7123"])
    assert cfg.viewer and cfg.viewer_port == 7123 and cfg.viewer_host == "127.0.0.1"
    assert not build_config("hexplane", ["--data", str(dynamic_scene)]).viewer
    from darenerf_plugin.engine.run_dir import prepare_run_dir

    first = build_config("hexplane", ["--data", str(dynamic_scene), "--output-dir", str(tmp_path / "r")])
    _, lock = prepare_run_dir(first)
    lock.release()
    again = build_config("hexplane", ["--data", str(dynamic_scene), "--output-dir", str(tmp_path / "r"), "--resume",
                                      "--viewer", "--viewer-port", "7124"])
    run, lock = prepare_run_dir(again)  # watching a resumed run is not a different run
    lock.release()
    assert run == tmp_path / "r"


def test_training_with_viewer_renders_within_its_share_and_pauses(dynamic_scene, tmp_path):
    from darenerf_plugin.engine.trainer import Trainer
    from darenerf_plugin.viewer.render_job import ViewRequest
    from darenerf_plugin.viewer.training import training_viewer

    cfg = build_config("hexplane", ["--data", str(dynamic_scene), "--output-dir", str(tmp_path / "run"),
                                    "--max-steps", "6", "--datamanager.batch-size", "128", "--viewer",
                                    "--viewer-port", str(_free_port())])
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=16**3, final_voxels=16**3, upsample_steps=(),
                                         time_init=4, time_final=4)
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=())
    cfg.eval_images = 1
    trainer = Trainer(cfg, quiet=True)
    with training_viewer(trainer) as tv:
        r = tv.viewer.renderer
        r.config.settle_seconds = 0.0
        c2w = np.eye(4)
        c2w[:3, :4] = trainer.datamanager.train.cameras.c2w[0].numpy()
        r.set_view("probe", ViewRequest(c2w, 0.7, 1.0, 0.5), canvas=(24, 24))  # a browser's view, without one
        tv.viewer.paused.set()
        threading.Timer(1.5, tv.viewer.paused.clear).start()
        t0 = time.monotonic()
        trainer.train()
        wall = time.monotonic() - t0
        assert wall >= 1.5  # held while paused
        assert r.images_sent >= 1  # rendered while paused
        assert "step **6** / 6" in tv.viewer.training_info.content and "PSNR" in tv.viewer.training_info.content
    assert tv.viewer.stopped.is_set()


def test_duty_cycle_holds_rendering_to_its_share(dynamic_scene, tmp_path):
    from darenerf_plugin.engine.trainer import Trainer
    from darenerf_plugin.viewer.render_job import ViewRequest
    from darenerf_plugin.viewer.training import TrainingViewer
    from darenerf_plugin.viewer.server import ViewerConfig

    cfg = build_config("hexplane", ["--data", str(dynamic_scene), "--output-dir", str(tmp_path / "run"),
                                    "--max-steps", "12", "--datamanager.batch-size", "128"])
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=16**3, final_voxels=16**3, upsample_steps=(),
                                         time_init=4, time_final=4)
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=())
    cfg.eval_images = 1
    trainer = Trainer(cfg, quiet=True)
    tv = TrainingViewer(trainer, ViewerConfig(port=_free_port()))
    try:
        r = tv.viewer.renderer
        r.config.settle_seconds = 0.0
        c2w = np.eye(4)
        c2w[:3, :4] = trainer.datamanager.train.cameras.c2w[0].numpy()
        stop = threading.Event()

        def move():  # a camera that never rests: there is always something to render
            k = 0
            while not stop.is_set():
                k += 1
                r.set_view("probe", ViewRequest(c2w, 0.7 + 0.01 * (k % 5), 1.0, 0.5), canvas=(64, 64))
                time.sleep(0.05)

        mover = threading.Thread(target=move, daemon=True)
        mover.start()
        trainer.train()
        stop.set()
        mover.join(2)
        # the hook's render time: the share of the training time, plus at most the capped allowance and the last
        # chunk's overrun (unbounded, the moving 64 x 64 view would take seconds every step)
        assert r.render_seconds > 0
        assert r.render_seconds <= tv.duty.share * trainer.train_seconds + tv.duty.cap + 1.0
    finally:
        tv.close()


def test_view_command_serves_the_page_and_stops_on_ctrl_c(tiny_run):
    port = _free_port()
    exe = Path(sys.executable).parent / "darenerf-view"
    proc = subprocess.Popen([str(exe), "--run", str(tiny_run), "--port", str(port), "--device", "cpu"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"},
                            # a shell's background jobs (CI) inherit SIGINT ignored: give the command the default,
                            # as a terminal does
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        line = proc.stdout.readline()  # blocks until the URL is printed (or the process ends)
        assert f"viewer: http://127.0.0.1:{port}" in line, line + (proc.stderr.read() if proc.poll() is not None else "")
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=90).read().decode("utf-8", "replace")
        assert "<html" in page.lower()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=90) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    with socket.socket() as s:
        assert s.connect_ex(("127.0.0.1", port)) != 0


def test_view_command_errors(tmp_path):
    exe = Path(sys.executable).parent / "darenerf-view"
    proc = subprocess.run([str(exe), "--run", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "not a run folder" in proc.stderr and "Traceback" not in proc.stderr
    helptext = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=120).stdout
    assert "--port" in helptext and "--run" in helptext and "nerfstudio" in helptext


def test_keyframes_placed_in_the_viewer_save_as_a_nerfstudio_camera_path(tiny_run):
    import json
    import types

    from darenerf_plugin.engine.loading import load_run
    from darenerf_plugin.errors import ConfigError
    from darenerf_plugin.viewer.poses import viewer_to_c2w
    from darenerf_plugin.viewer.server import Viewer, ViewerConfig

    loaded = load_run(tiny_run, device="cpu")
    viewer = Viewer(loaded.pipeline.model, loaded.pipeline.datamanager, ViewerConfig(port=_free_port()), tiny_run,
                    "camera path test")
    try:
        with pytest.raises(ConfigError, match="at least 2 keyframes"):
            viewer.save_camera_path("path")
        poses = [(np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, -4.0])),
                 (np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0]), np.array([1.0, 0.0, -4.0]))]
        for k, (wxyz, pos) in enumerate(poses):
            viewer.time = 0.5 * k
            cam = types.SimpleNamespace(wxyz=wxyz, position=pos, fov=np.radians(50.0), aspect=1.25)
            viewer._add_keyframe(types.SimpleNamespace(client=types.SimpleNamespace(camera=cam)))
        viewer.path_fps.value, viewer.path_transition.value = 12, 0.5
        with pytest.raises(ConfigError, match="camera path name"):
            viewer.save_camera_path("../escape")
        path = viewer.save_camera_path("orbit")
        assert path == tiny_run / "camera_paths" / "orbit.json"
        data = json.loads(path.read_text())
        assert len(data["camera_path"]) == 6 and data["seconds"] == 0.5 and data["fps"] == 12
        assert (data["render_width"], data["render_height"]) == (16, 16)  # the training images' size by default
        np.testing.assert_allclose(np.array(data["keyframes"][1]["matrix"]).reshape(4, 4),
                                   viewer_to_c2w(*poses[1]), atol=1e-12)
        assert data["keyframes"][1]["render_time"] == 0.5 and data["keyframes"][0]["fov"] == pytest.approx(50.0)
        assert data["camera_path"][3]["render_time"] == pytest.approx(0.25)
    finally:
        viewer.stop()
