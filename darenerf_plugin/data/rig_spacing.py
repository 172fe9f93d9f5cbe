"""How far apart a multi-view rig's cameras stand, as the scene sees them.

A video rig's training cameras constrain the moving content's geometry only through the angles between them: at
one time each moving surface is seen once per camera, a sparse-view reconstruction. The angle two neighbouring
cameras subtend at the scene is what makes that problem hard or easy (baseline over depth, not the baseline
alone), so it is measured at a point of the scene: the rig's mean centre moved along its mean viewing direction by
the scene's typical depth (the median over the cameras of their depth bounds' midpoints, LLFF bounds being the
near / far z-depths of what each camera sees). For cameras that look at a common point from that distance, the
angles are exactly the ones between them around that point.
"""

from __future__ import annotations

import numpy as np


def rig_target(c2w: np.ndarray, depth: float) -> np.ndarray:
    """The point (3,) the rig looks at: its mean centre moved by ``depth`` along its mean viewing direction
    (OpenGL camera-to-world (N, 3, 4): the camera looks along -z)."""
    forward = -c2w[:, :, 2].mean(axis=0)
    norm = np.linalg.norm(forward)
    if not norm > 0:
        raise ValueError("the cameras' viewing directions cancel out: the rig has no common forward direction")
    return c2w[:, :, 3].mean(axis=0) + depth * forward / norm


def neighbour_angles(centres: np.ndarray, target: np.ndarray) -> np.ndarray:
    """For each camera centre (N, 3), the angle in degrees at ``target`` to its nearest other camera."""
    if len(centres) < 2:
        raise ValueError("a rig needs two cameras or more for an angle between them")
    v = centres - target
    dist = np.linalg.norm(v, axis=1, keepdims=True)
    if not (dist > 0).all():
        raise ValueError("a camera stands at the rig's target point")
    v = v / dist
    cos = np.clip(v @ v.T, -1.0, 1.0)
    np.fill_diagonal(cos, -np.inf)  # a camera is not its own neighbour
    return np.degrees(np.arccos(cos.max(axis=1)))


def rig_spacing_degrees(c2w: np.ndarray, bounds: np.ndarray) -> float:
    """Median over the cameras (N, 3, 4) of the angle to the nearest other camera, seen from the scene point
    :func:`rig_target` at the median of the depth bounds' (N, 2) midpoints."""
    depth = float(np.median(np.asarray(bounds, float).mean(axis=1)))
    c2w = np.asarray(c2w, float)
    return float(np.median(neighbour_angles(c2w[:, :, 3], rig_target(c2w, depth))))
