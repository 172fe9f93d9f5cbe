"""The viser web viewer of a run: scene box, camera frustums with thumbnails, the render from each browser's camera,
time / output controls, training status with pause / resume, and camera paths saved in nerfstudio's format."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import re
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from darenerf_plugin.errors import ConfigError
from darenerf_plugin.viewer.camera_path import Keyframe, camera_path_dict, write_camera_path
from darenerf_plugin.viewer.poses import c2w_to_viewer, vertical_fov, viewer_to_c2w
from darenerf_plugin.viewer.render_job import OUTPUTS, RenderJob, ViewRequest
from darenerf_plugin.viewer.scheduler import ProgressiveConfig, ViewRenderer

TRAIN_COLOR = (40, 110, 220)
TEST_COLOR = (230, 120, 30)
KEYFRAME_COLOR = (200, 20, 40)
BOX_COLOR = (90, 90, 90)
# frustums drawn per split at most (a video rig has one per camera, not per frame; a large capture is thinned)
MAX_FRUSTUMS = 120
THUMBNAIL_SIDE = 96
# seconds between updates of the status texts (each update is a websocket message)
STATUS_PERIOD = 0.25
# seconds for the play button to run once through [0, 1]
PLAY_LOOP_SECONDS = 6.0


def import_viser() -> Any:
    try:
        import viser
    except ImportError:
        raise ConfigError("the viewer needs viser: pip install 'darenerf[viewer]'") from None
    return viser


@dataclasses.dataclass
class ViewerConfig:
    """The web viewer."""

    host: str = "127.0.0.1"
    """Address the viewer's server binds to (127.0.0.1: this machine only; 0.0.0.0: every interface)."""
    port: int = 7007
    """Port of the viewer's page and websocket (nerfstudio's default)."""
    progressive: ProgressiveConfig = dataclasses.field(default_factory=ProgressiveConfig)
    """Progressive rendering."""


def _box_segments(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.stack([[corners[i], corners[j]] for i, j in edges])


def _thumbnail(pixels: np.ndarray) -> np.ndarray:
    """A small RGB copy of a uint8 image (alpha composited on white), long side about THUMBNAIL_SIDE."""
    s = max(1, math.ceil(max(pixels.shape[:2]) / THUMBNAIL_SIDE))
    img = pixels[::s, ::s].astype(np.float32)
    if img.shape[-1] == 4:
        a = img[..., 3:4] / 255.0
        img = img[..., :3] * a + 255.0 * (1 - a)
    return np.ascontiguousarray(img[..., :3].astype(np.uint8))


def distinct_views(c2w: np.ndarray, limit: int) -> list[int]:
    """Indices of cameras at distinct positions (the first frame of each), thinned evenly to ``limit``."""
    centres = np.round(c2w[:, :3, 3], 4)
    _, first = np.unique(centres, axis=0, return_index=True)
    idx = sorted(first.tolist())
    if len(idx) > limit:
        idx = [idx[round(k * (len(idx) - 1) / (limit - 1))] for k in range(limit)]
    return idx


class Viewer:
    """A viser server showing one run.

    Args:
        model: the model to render.
        datamanager: the run's datamanager (splits, ray conventions).
        config: server and progressive rendering settings.
        run_dir: the run folder (camera paths go to ``<run>/camera_paths/``).
        title: shown at the top of the panel.
        training: show the training panel (step, loss, PSNR, pause / resume).
    """

    def __init__(self, model: Any, datamanager: Any, config: ViewerConfig, run_dir: Path, title: str,
                 training: bool = False):
        viser = import_viser()
        self.config = config
        self.run_dir = Path(run_dir)
        self.datamanager = datamanager
        self.train_data = datamanager.train
        self.test_data = datamanager.test
        self.dynamic = bool(self.train_data.dynamic)
        self.renderer = ViewRenderer(model, datamanager, self.dynamic, self._send, config.progressive)
        self.time = 0.0
        self.output = "rgb"
        self.paused = threading.Event()
        self.playing = threading.Event()
        self.stopped = threading.Event()
        self.keyframes: list[tuple[Keyframe, Any]] = []
        self._render_thread: threading.Thread | None = None
        self._play_thread: threading.Thread | None = None
        self._status_at = 0.0
        try:
            # viser prints its own banner; the commands print the URL (viser moves to the next free port when the
            # asked one is taken, so the URL printed is the one served)
            with contextlib.redirect_stdout(io.StringIO()):
                self.server = viser.ViserServer(host=config.host, port=config.port, label="darenerf", verbose=False)
        except OSError as exc:
            raise ConfigError(f"viewer: cannot listen on {config.host}:{config.port} ({exc.strerror or exc}); "
                              f"choose another port") from None
        self.port = self.server.get_port()
        self._scene()
        self._gui(title, training)
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(lambda client: self.renderer.remove_view(client.client_id))

    @property
    def url(self) -> str:
        return f"http://{self.config.host}:{self.port}"

    # ------------------------------------------------------------------ scene
    def _world_box(self) -> tuple[np.ndarray, np.ndarray]:
        # NDC scenes are sampled in an NDC box; the page shows the world, so it draws the world-space box
        box = self.train_data.scene_box if self.datamanager.plan.ndc else np.array(self.datamanager.plan.box)
        box = np.asarray(box, dtype=np.float64)
        return box[0], box[1]

    def _scene(self) -> None:
        scene = self.server.scene
        c2w = self.train_data.cameras.c2w.double().numpy()
        up = c2w[:, :3, 1].mean(0)
        if np.linalg.norm(up) > 1e-6:
            scene.set_up_direction(tuple(up / np.linalg.norm(up)))
        lo, hi = self._world_box()
        self.centre = (lo + hi) / 2
        self.box = scene.add_line_segments("/scene_box", _box_segments(lo, hi), BOX_COLOR, thickness=2.0,
                                           thickness_units="screen")
        extent = float(np.linalg.norm(hi - lo))
        self.frustum_scale = 0.06 * extent if extent > 0 else 0.1
        self.frustums = []
        for split, data, color in (("train", self.train_data, TRAIN_COLOR), ("test", self.test_data, TEST_COLOR)):
            if data is None or len(data.images) == 0:
                continue
            cams = data.cameras
            for i in distinct_views(cams.c2w.double().numpy(), MAX_FRUSTUMS):
                wxyz, pos = c2w_to_viewer(cams.c2w[i].double().numpy())
                h, w = int(cams.height[i]), int(cams.width[i])
                fov = vertical_fov(float(cams.fy[i]), h)
                handle = scene.add_camera_frustum(
                    f"/cameras/{split}/{i}", fov=fov, aspect=w / h, scale=self.frustum_scale, color=color,
                    image=_thumbnail(np.asarray(data.images.image(i))), format="jpeg", jpeg_quality=80,
                    wxyz=wxyz, position=pos, thickness=2.0, thickness_units="screen")
                handle.on_click(self._fly_to(split, data.image_names[i], wxyz, pos, fov))
                self.frustums.append(handle)

    def _fly_to(self, split: str, name: str, wxyz: np.ndarray, pos: np.ndarray, fov: float):
        def go(event: Any) -> None:
            forward = viewer_to_c2w(wxyz, pos)[:3, 2] * -1
            dist = float(np.linalg.norm(self.centre - pos)) or 1.0
            with event.client.atomic():
                event.client.camera.fov = fov
                event.client.camera.wxyz = wxyz
                event.client.camera.position = pos
                event.client.camera.look_at = pos + forward * dist
            self.picked.content = f"**{split}** view `{name}`"
        return go

    def _initial_camera(self) -> tuple[np.ndarray, np.ndarray, float]:
        data = self.test_data if self.test_data is not None and len(self.test_data.images) else self.train_data
        cams = data.cameras
        wxyz, pos = c2w_to_viewer(cams.c2w[0].double().numpy())
        return wxyz, pos, vertical_fov(float(cams.fy[0]), float(cams.height[0]))

    # ------------------------------------------------------------------ GUI
    def _gui(self, title: str, training: bool) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="medium")
        gui.add_markdown(f"**{title}**")
        with gui.add_folder("View"):
            self.output_select = gui.add_dropdown("Output", OUTPUTS, initial_value="rgb",
                                                  hint="rgb, depth (turbo colour map) or accumulated opacity")
            self.output_select.on_update(lambda _: self._set_output(self.output_select.value))
            if self.dynamic:
                self.time_slider = gui.add_slider("Time", 0.0, 1.0, 0.01, 0.0, hint="scene time in [0, 1]")
                self.time_slider.on_update(lambda _: self._set_time(float(self.time_slider.value)))
                self.play_button = gui.add_button("Play", hint="run through time")
                self.play_button.on_click(lambda _: self._toggle_play())
            self.resolution = gui.add_slider("Max resolution", 64, 2048, 32, self.config.progressive.max_resolution,
                                             hint="long side of the full-resolution render")
            self.resolution.on_update(lambda _: self._set_resolution(int(self.resolution.value)))
            self.show_cameras = gui.add_checkbox("Show cameras", True)
            self.show_cameras.on_update(lambda _: self._show_cameras(self.show_cameras.value))
            self.render_info = gui.add_markdown("waiting for the first render")
            self.picked = gui.add_markdown("click a camera to look through it")
        self.training_info = None
        if training:
            with gui.add_folder("Training"):
                self.training_info = gui.add_markdown("starting")
                self.pause_button = gui.add_button("Pause training", hint="pause / resume the optimisation")
                self.pause_button.on_click(lambda _: self._toggle_pause())
        with gui.add_folder("Camera path", expand_by_default=False):
            add = gui.add_button("Add keyframe", hint="add the current view as a keyframe")
            add.on_click(self._add_keyframe)
            clear = gui.add_button("Clear keyframes")
            clear.on_click(lambda _: self._clear_keyframes())
            self.path_fps = gui.add_number("FPS", 30, min=1, max=240, step=1)
            self.path_transition = gui.add_number("Seconds per keyframe", 2.0, min=0.1, max=60.0, step=0.1)
            self.path_loop = gui.add_checkbox("Loop", False)
            h, w = self.train_data.images.hw
            self.path_width = gui.add_number("Render width", int(w), min=1, max=8192, step=1)
            self.path_height = gui.add_number("Render height", int(h), min=1, max=8192, step=1)
            self.path_name = gui.add_text("File name", "camera_path")
            save = gui.add_button("Save camera path", hint="write <run>/camera_paths/<name>.json (nerfstudio format)")
            save.on_click(lambda _: self.path_status.__setattr__("content", self._save_path_message()))
            self.path_status = gui.add_markdown("0 keyframes")

    def _set_output(self, output: str) -> None:
        self.output = output
        self._refresh_all()

    def _set_time(self, t: float) -> None:
        self.time = min(max(t, 0.0), 1.0)
        self._refresh_all()

    def _set_resolution(self, side: int) -> None:
        self.renderer.config.max_resolution = side
        self._refresh_all()

    def _show_cameras(self, visible: bool) -> None:
        for f in self.frustums:
            f.visible = visible
        self.box.visible = visible

    def _toggle_pause(self) -> None:
        if self.paused.is_set():
            self.paused.clear()
            self.pause_button.label = "Pause training"
        else:
            self.paused.set()
            self.pause_button.label = "Resume training"

    def _toggle_play(self) -> None:
        if self.playing.is_set():
            self.playing.clear()
            self.play_button.label = "Play"
            return
        self.playing.set()
        self.play_button.label = "Stop"

        def run() -> None:
            tick = 0.1
            while self.playing.is_set() and not self.stopped.is_set():
                self.time_slider.value = round((self.time + tick / PLAY_LOOP_SECONDS) % 1.0, 4)
                time.sleep(tick)

        self._play_thread = threading.Thread(target=run, name="viewer-play", daemon=True)
        self._play_thread.start()

    # ------------------------------------------------------------------ clients
    def _connect(self, client: Any) -> None:
        wxyz, pos, fov = self._initial_camera()
        forward = viewer_to_c2w(wxyz, pos)[:3, 2] * -1
        dist = float(np.linalg.norm(self.centre - pos)) or 1.0
        with client.atomic():
            client.camera.fov = fov
            client.camera.wxyz = wxyz
            client.camera.position = pos
            client.camera.look_at = pos + forward * dist
        client.camera.on_update(lambda cam: self._update_view(cam.client))

    def request_for(self, camera: Any) -> ViewRequest:
        """The render request of a viser camera handle."""
        return ViewRequest(c2w=viewer_to_c2w(camera.wxyz, camera.position), fov=float(camera.fov),
                           aspect=float(camera.aspect), time=self.time, output=self.output)

    def _update_view(self, client: Any) -> None:
        cam = client.camera
        self.renderer.set_view(client.client_id, self.request_for(cam), canvas=(cam.image_height, cam.image_width))

    def _refresh_all(self) -> None:
        for client in self.server.get_clients().values():
            try:
                self._update_view(client)
            except AssertionError:  # no camera message from this client yet
                pass

    def _send(self, view_id: Any, img: np.ndarray, job: RenderJob) -> None:
        client = self.server.get_clients().get(view_id)
        if client is None:
            return
        client.scene.set_background_image(img, format="jpeg", jpeg_quality=90)
        now = time.monotonic()
        if now - self._status_at > STATUS_PERIOD or job.key[2] == 1:
            self._status_at = now
            level = "full" if job.key[2] == 1 else "preview"
            self.render_info.content = (f"{level} {job.width}x{job.height} · "
                                        f"{self.renderer.speed.rays_per_sec / 1000:.1f}k rays/s")

    # ------------------------------------------------------------------ camera paths
    def _add_keyframe(self, event: Any) -> None:
        cam = event.client.camera
        kf = Keyframe(c2w=viewer_to_c2w(cam.wxyz, cam.position), fov=math.degrees(float(cam.fov)),
                      aspect=float(cam.aspect), time=self.time if self.dynamic else None)
        handle = self.server.scene.add_camera_frustum(
            f"/keyframes/{len(self.keyframes)}", fov=float(cam.fov), aspect=float(cam.aspect),
            scale=self.frustum_scale, color=KEYFRAME_COLOR, wxyz=cam.wxyz, position=cam.position,
            thickness=3.0, thickness_units="screen")
        self.keyframes.append((kf, handle))
        self.path_status.content = f"{len(self.keyframes)} keyframes"

    def _clear_keyframes(self) -> None:
        for _, handle in self.keyframes:
            handle.remove()
        self.keyframes.clear()
        self.path_status.content = "0 keyframes"

    def save_camera_path(self, name: str) -> Path:
        """Write the keyframes as ``<run>/camera_paths/<name>.json``."""
        if not re.fullmatch(r"[A-Za-z0-9._-]+", name) or name.startswith("."):
            raise ConfigError(f"camera path name {name!r}: use letters, digits, '.', '_' and '-'")
        if len(self.keyframes) < 2:
            raise ConfigError(f"a camera path needs at least 2 keyframes, {len(self.keyframes)} placed")
        data = camera_path_dict([kf for kf, _ in self.keyframes], fps=float(self.path_fps.value),
                                transition_sec=float(self.path_transition.value),
                                render_width=int(self.path_width.value), render_height=int(self.path_height.value),
                                loop=bool(self.path_loop.value))
        stem = name[:-5] if name.endswith(".json") else name
        return write_camera_path(self.run_dir / "camera_paths" / f"{stem}.json", data)

    def _save_path_message(self) -> str:
        try:
            path = self.save_camera_path(str(self.path_name.value))
        except (ConfigError, ValueError, OSError) as exc:
            return f"not saved: {exc}"
        return f"saved `{path}`; render it with `darenerf-render --run {self.run_dir} --path {path}`"

    # ------------------------------------------------------------------ training and lifetime
    def training_status(self, step: int, max_steps: int, scalars: dict[str, float] | None, force: bool = False) -> None:
        """Show the step, loss and PSNR (throttled to a few updates a second)."""
        if self.training_info is None:
            return
        now = time.monotonic()
        if not force and now - self._status_at < STATUS_PERIOD:
            return
        self._status_at = now
        state = "paused" if self.paused.is_set() else ("finished" if step >= max_steps else "training")
        text = f"step **{step}** / {max_steps} · {state}"
        if scalars:
            text += f"  \nloss {scalars['loss']:.5f} · PSNR {scalars['train_psnr']:.2f} dB"
            if "rays_per_sec" in scalars:
                text += f" · {scalars['rays_per_sec']:.0f} rays/s"
        self.training_info.content = text

    def start_render_thread(self) -> None:
        """Render in a thread of its own (when no training loop hands the viewer its time slices)."""
        if self._render_thread is None:
            self._render_thread = threading.Thread(target=self.renderer.serve, args=(self.stopped,),
                                                   name="viewer-render", daemon=True)
            self._render_thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop rendering and playing, and shut the server down."""
        self.stopped.set()
        self.playing.clear()
        with self.renderer.lock:
            self.renderer.wake.notify_all()
        for t in (self._render_thread, self._play_thread):
            if t is not None:
                t.join(timeout)
        with contextlib.redirect_stdout(io.StringIO()):  # viser says "Server stopped"; the commands speak for it
            self.server.stop()
