"""The rig-spacing measure the hierarchical sampler's wide-rig rule reads: golden cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from darenerf_plugin.data.rig_spacing import neighbour_angles, rig_spacing_degrees, rig_target


def look_at(centre, target) -> np.ndarray:
    """OpenGL camera-to-world (3, 4) at ``centre`` looking at ``target`` (+z up)."""
    centre, target = np.asarray(centre, float), np.asarray(target, float)
    fwd = (target - centre) / np.linalg.norm(target - centre)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(x, fwd), -fwd, centre], axis=1)


@pytest.mark.parametrize("n, step", [(5, 22.5), (8, 10.0), (3, 40.0)])
def test_an_arc_around_its_target_is_spaced_by_its_angular_step(n, step):
    """n cameras on an arc of radius r around the origin, their depth bounds centred on r * mean(cos): the rig's
    mean centre, r * mean(cos) in front of the origin, moved by that depth along the mean (symmetric) viewing
    direction lands on the origin, so every neighbour angle is the arc's step."""
    r = 3.0
    ang = np.radians(step * (np.arange(n) - (n - 1) / 2))
    c2w = np.stack([look_at([r * math.sin(a), -r * math.cos(a), 0.0], [0, 0, 0]) for a in ang])
    depth = r * float(np.cos(ang).mean())
    assert rig_target(c2w, depth) == pytest.approx(np.zeros(3), abs=1e-12)
    bounds = np.stack([np.full(n, depth - 1.0), np.full(n, depth + 1.0)], 1)  # midpoints at the depth
    np.testing.assert_allclose(neighbour_angles(c2w[:, :, 3], np.zeros(3)), step, rtol=1e-9)
    assert rig_spacing_degrees(c2w, bounds) == pytest.approx(step, rel=1e-9)


def test_two_parallel_cameras_subtend_twice_the_half_baseline_angle():
    """Two cameras b apart looking along +y: seen from depth d in front of their midpoint, 2 atan(b / 2d)."""
    b, d = 0.4, 5.0
    c2w = np.stack([look_at([x, 0.0, 0.0], [x, 10.0, 0.0]) for x in (-b / 2, b / 2)])
    assert rig_target(c2w, d) == pytest.approx([0.0, d, 0.0])
    want = math.degrees(2 * math.atan(b / (2 * d)))
    assert rig_spacing_degrees(c2w, np.array([[d - 2, d + 2], [d - 1, d + 1]])) == pytest.approx(want, rel=1e-12)
    # a similarity transform of the world (scale, rotation, shift) leaves the angles as they are
    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    moved = np.concatenate([rot @ c2w[:, :, :3], (3.0 * c2w[:, :, 3] @ rot.T + 7.0)[..., None]], axis=2)
    assert rig_spacing_degrees(moved, 3.0 * np.array([[d, d], [d, d]])) == pytest.approx(want, rel=1e-9)


def test_each_camera_takes_its_nearest_neighbour_and_the_median_ignores_one_far_camera():
    """Four cameras 2 degrees apart and one 30 degrees beyond them, on an arc around the origin: the nearest-
    neighbour angles are 2, 2, 2, 2 (the fourth's nearest is the third, not the far one) and 30; the spacing, their
    median seen from the origin (depth bounds centred on the distance that puts the rig's target there), is 2."""
    deg = np.array([0.0, 2.0, 4.0, 6.0, 36.0])
    ang = np.radians(deg)
    c2w = np.stack([look_at([4 * math.sin(a), -4 * math.cos(a), 0.0], [0, 0, 0]) for a in ang])
    np.testing.assert_allclose(neighbour_angles(c2w[:, :, 3], np.zeros(3)), [2, 2, 2, 2, 30], rtol=1e-9)
    # on a circle the mean viewing direction points from the mean centre at the origin: |mean centre| away
    depth = float(np.linalg.norm(c2w[:, :, 3].mean(axis=0)))
    np.testing.assert_allclose(rig_target(c2w, depth), np.zeros(3), atol=1e-12)
    bounds = np.stack([np.full(5, depth - 1.0), np.full(5, depth + 1.0)], 1)
    assert rig_spacing_degrees(c2w, bounds) == pytest.approx(2.0, rel=1e-9)


def test_degenerate_rigs_are_refused():
    with pytest.raises(ValueError, match="two cameras"):
        neighbour_angles(np.zeros((1, 3)), np.ones(3))
    with pytest.raises(ValueError, match="target"):
        neighbour_angles(np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.zeros(3))
    facing = np.stack([look_at([0, -1, 0], [0, 0, 0]), look_at([0, 1, 0], [0, 0, 0])])
    with pytest.raises(ValueError, match="forward direction"):
        rig_target(facing, 1.0)
