"""Viewer pose conversions and nerfstudio camera paths: hand-computed cases and round trips."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from darenerf_plugin.viewer.camera_path import Keyframe, camera_path_dict, interpolate, write_camera_path
from darenerf_plugin.viewer.poses import (c2w_to_viewer, matrix_to_quat, quat_to_matrix, slerp, vertical_fov,
                                          viewer_to_c2w)


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def test_identity_viewer_camera_looks_down_world_z():
    # viser's identity camera (OpenCV) looks along +z with +y down: in OpenGL axes its -z (view) is world +z
    c2w = viewer_to_c2w(np.array([1.0, 0, 0, 0]), np.array([1.0, 2.0, 3.0]))
    np.testing.assert_allclose(c2w[:3, :3], np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(-c2w[:3, 2], [0, 0, 1])
    np.testing.assert_allclose(c2w[:3, 3], [1, 2, 3])


def test_quaternion_of_90_degrees_about_z():
    np.testing.assert_allclose(quat_to_matrix(np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])),
                               _rot("z", math.pi / 2), atol=1e-12)


@pytest.mark.parametrize("angles", [(0.3, -1.2, 2.9), (math.pi, 0.0, 0.0), (0.0, math.pi, 0.1), (2.0, 0.5, -3.0)])
def test_pose_round_trips(angles):
    rot = _rot("z", angles[0]) @ _rot("y", angles[1]) @ _rot("x", angles[2])
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(rot)), rot, atol=1e-12)
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = rot, [0.5, -1.0, 2.0]
    wxyz, pos = c2w_to_viewer(c2w)
    np.testing.assert_allclose(viewer_to_c2w(wxyz, pos), c2w, atol=1e-12)


def test_slerp_halfway_is_half_the_angle():
    q = slerp(np.array([1.0, 0, 0, 0]), matrix_to_quat(_rot("x", 1.0)), 0.5)
    np.testing.assert_allclose(quat_to_matrix(q), _rot("x", 0.5), atol=1e-12)


def test_vertical_fov():
    assert vertical_fov(50.0, 100.0) == pytest.approx(math.pi / 2)


def _kf(x: float, t: float | None = None, fov: float = 50.0) -> Keyframe:
    c2w = np.eye(4)
    c2w[:3, :3] = _rot("y", x)
    c2w[:3, 3] = [x, 0.0, 4.0]
    return Keyframe(c2w=c2w, fov=fov, aspect=1.5, time=t)


def test_camera_path_is_nerfstudio_format(tmp_path):
    kfs = [_kf(0.0, 0.0, 40.0), _kf(1.0, 0.5, 60.0), _kf(2.0, 1.0, 40.0)]
    data = camera_path_dict(kfs, fps=10, transition_sec=1.5, render_width=120, render_height=80)
    # the keys nerfstudio's render panel writes
    assert set(data) == {"default_fov", "default_time", "default_transition_sec", "keyframes", "camera_type",
                         "render_height", "render_width", "fps", "seconds", "is_cycle", "smoothness_value",
                         "camera_path"}
    assert data["camera_type"] == "perspective" and data["seconds"] == 3.0 and data["fps"] == 10
    assert (data["render_width"], data["render_height"]) == (120, 80)
    assert len(data["camera_path"]) == 30  # fps * seconds
    assert set(data["keyframes"][1]) == {"matrix", "fov", "aspect", "override_transition_enabled",
                                         "override_transition_sec", "render_time", "override_time_enabled"}
    first, mid = data["camera_path"][0], data["camera_path"][15]
    assert set(first) == {"camera_to_world", "fov", "aspect", "render_time"}
    # row-major 4x4: the translation sits at indices 3, 7, 11 and the last row is 0 0 0 1
    np.testing.assert_allclose(np.array(first["camera_to_world"]).reshape(4, 4), kfs[0].c2w, atol=1e-12)
    np.testing.assert_allclose(np.array(mid["camera_to_world"]).reshape(4, 4), kfs[1].c2w, atol=1e-12)
    assert mid["camera_to_world"][3] == pytest.approx(1.0) and mid["camera_to_world"][12:] == [0, 0, 0, 1]
    assert (mid["fov"], mid["render_time"], mid["aspect"]) == (pytest.approx(60.0), pytest.approx(0.5), 1.5)
    out = write_camera_path(tmp_path / "camera_paths" / "p.json", data)
    assert json.loads(out.read_text()) == data


def test_camera_path_of_two_keyframes_passes_the_midpoint_and_static_has_no_time():
    frames = interpolate([_kf(0.0), _kf(2.0)], n_frames=4)
    np.testing.assert_allclose(frames[2][0][:3, 3], [1.0, 0.0, 4.0], atol=1e-12)  # u = 1/2: symmetric tangents
    np.testing.assert_allclose(frames[2][0][:3, :3], _rot("y", 1.0), atol=1e-12)
    assert all(t is None for _, _, t in frames)
    data = camera_path_dict([_kf(0.0), _kf(2.0)], fps=5, transition_sec=1, render_width=8, render_height=8,
                            loop=True)
    assert "render_time" not in data["camera_path"][0] and "default_time" not in data
    assert data["seconds"] == 2.0 and len(data["camera_path"]) == 10  # a loop also returns to the first keyframe
    np.testing.assert_allclose(np.array(data["camera_path"][5]["camera_to_world"]).reshape(4, 4)[:3, 3],
                               [2.0, 0.0, 4.0], atol=1e-12)


def test_camera_path_needs_two_keyframes():
    with pytest.raises(ValueError, match="at least 2 keyframes"):
        camera_path_dict([_kf(0.0)], fps=30, transition_sec=1, render_width=8, render_height=8)
