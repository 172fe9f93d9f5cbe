"""Camera paths: nerfstudio's camera-path JSON as its viewer writes it, the made paths (spiral = NeRF's LLFF spiral,
orbit, interpolate), depth outputs, and bad path files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.data import poses as P
from darenerf_plugin.engine import camera_paths as cp
from darenerf_plugin.engine.outputs import depth_range, expected_depth, save_raw_depth, turbo
from darenerf_plugin.errors import DataError
from darenerf_plugin.kernels.rays import ndc_rays

# a path as nerfstudio's viewer (render_panel.py) saves it: keyframes plus the interpolated camera_path
VIEWER_PATH = {
    "default_fov": 75.0, "default_transition_sec": 2.0, "keyframes": [
        {"matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 2, 0, 0, 0, 1], "fov": 50, "aspect": 1.5}],
    "camera_type": "perspective", "render_height": 40, "render_width": 60, "fps": 24, "seconds": 0.125,
    "is_cycle": False, "smoothness_value": 0.5,
    "camera_path": [
        {"camera_to_world": [1, 0, 0, 0.1 * i, 0, 1, 0, 0, 0, 0, 1, 2, 0, 0, 0, 1], "fov": 50, "aspect": 1.5,
         "render_time": i / 2} for i in range(3)],
}


def test_reads_nerfstudio_viewer_paths(tmp_path):
    f = tmp_path / "path.json"
    f.write_text(json.dumps(VIEWER_PATH))
    path = cp.read_camera_path(f)
    assert len(path) == 3 and (path.width, path.height) == (60, 40)
    assert path.fps == pytest.approx(3 / 0.125)  # ns-render: entries / seconds
    np.testing.assert_allclose(path.c2w[2, :, 3], [0.2, 0, 2])
    np.testing.assert_allclose(path.fx, 20 / math.tan(math.radians(25)))  # (H / 2) / tan(fov / 2), vertical fov
    np.testing.assert_allclose(path.cx, 30) and np.testing.assert_allclose(path.cy, 20)
    np.testing.assert_allclose(path.times, [0, 0.5, 1.0])
    # what we write reads back the same (and is what ns-render reads)
    cp.write_camera_path(path, tmp_path / "again.json")
    again = cp.read_camera_path(tmp_path / "again.json")
    for k in ("c2w", "fx", "fy", "cx", "cy", "times"):
        np.testing.assert_allclose(getattr(again, k), getattr(path, k), atol=1e-9)
    assert again.fps == pytest.approx(path.fps)


@pytest.mark.parametrize(("change", "needle"), [
    (lambda m: m.pop("camera_path"), r"\[camera_path\]: missing or empty \(the file has keyframes only"),
    (lambda m: m.update(camera_type="fisheye"), r"\[camera_type\]: 'fisheye' cameras are not supported"),
    (lambda m: m["camera_path"][1].update(camera_to_world=[1] * 15), r"camera_path\[1\]\.camera_to_world.*16"),
    (lambda m: m["camera_path"][0].update(fov=0), r"camera_path\[0\]\.fov\]: must be positive"),
    (lambda m: m.update(render_width=12.5), r"\[render_width\]: expected a positive integer"),
])
def test_bad_paths_name_the_field(tmp_path, change, needle):
    meta = json.loads(json.dumps(VIEWER_PATH))
    change(meta)
    f = tmp_path / "path.json"
    f.write_text(json.dumps(meta))
    with pytest.raises(DataError, match=needle):
        cp.read_camera_path(f)


def _llff_cameras():
    rng = np.random.default_rng(0)
    c2w = []
    for _ in range(12):
        eye = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)])
        c2w.append(cp.look_at(eye, np.array([0.0, 0.0, -4.0]), np.array([0.0, 1.0, 0.0])))
    c2w = np.stack(c2w)
    bounds = np.tile([1.5, 9.0], (12, 1))
    return P.normalize_forward_facing(c2w, bounds)[:2]


def test_spiral_is_nerfs_llff_spiral_on_recentred_cameras():
    c2w, bounds = _llff_cameras()
    path = cp.spiral(c2w, 30, cp.llff_focus_depth(bounds), 100.0, 100.0, 64, 48)
    np.testing.assert_allclose(path.c2w, P.spiral_path(c2w, bounds, n_views=30), atol=1e-9)


def test_spiral_follows_the_cameras_in_any_world():
    """Moving the whole rig by a rigid motion moves its spiral by the same motion."""
    c2w, bounds = _llff_cameras()
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r = np.eye(3) + math.sin(0.7) * k + (1 - math.cos(0.7)) * k @ k
    m = np.concatenate([r, [[1.0], [2.0], [-3.0]]], axis=1)
    moved = np.einsum("ij,njk->nik", P.to_homogeneous(m[None])[0], P.to_homogeneous(c2w))[:, :3]
    a = cp.spiral(c2w, 8, 3.0, 1, 1, 8, 8).c2w
    b = cp.spiral(moved, 8, 3.0, 1, 1, 8, 8).c2w
    np.testing.assert_allclose(np.einsum("ij,njk->nik", P.to_homogeneous(m[None])[0], P.to_homogeneous(a))[:, :3],
                               b, atol=1e-9)


def test_orbit_circles_the_point_the_cameras_look_at(look_at):
    centre = np.array([0.2, -0.1, 0.3])
    eyes = [centre + np.array([3 * math.cos(a), 3 * math.sin(a), 1.0]) for a in np.linspace(0, 5, 7)]
    c2w = np.stack([look_at(e, centre)[:3] for e in eyes])
    np.testing.assert_allclose(cp.orbit_centre(c2w, np.zeros((2, 3))), centre, atol=1e-9)
    path = cp.orbit(c2w, 16, centre, 50, 50, 32, 32)
    rel = path.c2w[:, :, 3] - centre
    np.testing.assert_allclose(np.linalg.norm(rel[:, :2], axis=1), 3.0, atol=1e-9)
    np.testing.assert_allclose(rel[:, 2], 1.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("ij,ij->i", -path.c2w[:, :, 2], -P.normalize(rel)), 1.0, atol=1e-9)
    np.testing.assert_allclose(path.c2w[0, :, 3], eyes[0], atol=1e-9)  # starts at the first camera


def test_interpolate_passes_through_the_cameras(look_at):
    c2w = np.stack([look_at(np.array([4.0, 0, 1]), np.zeros(3))[:3], look_at(np.array([0, 4.0, 1]), np.zeros(3))[:3]])
    path = cp.interpolate(c2w, np.array([10.0, 20.0]), np.array([10.0, 20.0]), 5, 16, 16, (16, 16),
                          times=np.array([0.0, 1.0]))
    np.testing.assert_allclose(path.c2w[[0, -1]], c2w, atol=1e-9)
    np.testing.assert_allclose(path.fx, [10, 12.5, 15, 17.5, 20])
    np.testing.assert_allclose(path.times, [0, 0.25, 0.5, 0.75, 1])
    r = path.c2w[2, :, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)


def test_expected_depth_and_ndc_depth():
    acc = torch.tensor([0.5, 1.0, 0.0])
    np.testing.assert_allclose(expected_depth(torch.tensor([1.0, 3.0, 0.0]), acc, ndc=False).numpy(), [2, 3, 0])
    # a point at z-depth D on an NDC ray sits at t = 1 - 1 / D (near plane 1): its depth reads back as D
    o = torch.tensor([[0.1, -0.2, 0.0]])
    d = torch.nn.functional.normalize(torch.tensor([[0.2, 0.1, -1.0]]), dim=-1)
    depth = 5.0
    point = o + (depth - 0.0) / float(-d[0, 2]) * d
    on, dn = ndc_rays(o, d, 64.0, 48.0, 50.0, near=1.0)
    z_ndc = 1.0 + 2.0 / float(point[0, 2])  # the point's NDC z (NeRF App. C, near plane 1)
    t = (z_ndc - float(on[0, 2])) / float(dn[0, 2])
    assert float(expected_depth(torch.tensor([t]), torch.tensor([1.0]), ndc=True)) == pytest.approx(depth, rel=1e-4)


def test_raw_depth_round_trips_and_an_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch):
    import imageio.v3 as iio

    depth = np.array([[0.5, 1.25], [70.0, 0.0]], dtype=np.float32)
    out = save_raw_depth(tmp_path / "d" / "r_000", depth, "npy", 1000.0)
    np.testing.assert_array_equal(np.load(out), depth)
    png = save_raw_depth(tmp_path / "d" / "r_000", depth, "png16", 1000.0)
    read = iio.imread(png)
    assert read.dtype == np.uint16 and read.tolist() == [[500, 1250], [65535, 0]]  # 70 m clips at 65.535
    # a write that fails midway (disk full, kill) leaves the earlier file whole and no temporary beside it
    def torn(file, arr):
        fh = open(file, "wb") if isinstance(file, (str, Path)) else file
        fh.write(b"\x93NUMPY torn")
        fh.flush()
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "save", torn)
    with pytest.raises(Exception):
        save_raw_depth(tmp_path / "d" / "r_000", depth * 2, "npy", 1000.0)
    np.testing.assert_array_equal(np.load(out), depth)
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["r_000.npy", "r_000.png"]


def test_turbo_range_and_endpoints():
    depth = np.linspace(1, 2, 100).reshape(10, 10)
    lo, hi = depth_range(depth, np.ones_like(depth))
    assert lo == pytest.approx(np.percentile(depth, 1)) and hi == pytest.approx(np.percentile(depth, 99))
    img = turbo(depth, lo, hi)
    assert img.dtype == np.uint8 and img.shape == (10, 10, 3)
    np.testing.assert_array_equal(img[0, 0], turbo(np.array([[-5.0]]), lo, hi)[0, 0])  # clipped below


def test_reads_the_paths_the_viewer_saves(tmp_path):
    """The viewer's camera-path writer and the renderer's reader agree on every frame."""
    from darenerf_plugin.viewer.camera_path import Keyframe, camera_path_dict, interpolate, write_camera_path

    a, b = np.eye(4), np.eye(4)
    b[:3, 3] = [1.0, 0.5, -0.2]
    kfs = [Keyframe(a, 60.0, 1.5, 0.0), Keyframe(b, 40.0, 1.5, 1.0)]
    f = write_camera_path(tmp_path / "v.json", camera_path_dict(kfs, fps=8, transition_sec=1.0, render_width=30,
                                                                   render_height=20))
    path = cp.read_camera_path(f)
    frames = interpolate(kfs, 8)
    assert len(path) == 8 and path.fps == pytest.approx(8)
    np.testing.assert_allclose(path.c2w, np.stack([c[:3] for c, _, _ in frames]), atol=1e-12)
    np.testing.assert_allclose(path.fy, [10 / math.tan(math.radians(fov) / 2) for _, fov, _ in frames])
    np.testing.assert_allclose(path.times, [t for _, _, t in frames])
