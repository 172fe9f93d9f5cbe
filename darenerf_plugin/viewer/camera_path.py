"""Camera paths in nerfstudio's JSON format (what its viewer's render panel writes and ``ns-render camera-path``
reads), from keyframes placed in the viewer.

The file holds the keyframes (``matrix``: OpenGL camera-to-world 4x4 flattened row-major, ``fov`` in degrees,
``aspect``) and the interpolated ``camera_path``: ``fps * seconds`` frames, each with ``camera_to_world`` (16
floats, row-major), the vertical ``fov`` in degrees and ``aspect``, plus ``render_time`` in [0, 1] for dynamic
scenes. Top level: ``render_height``, ``render_width``, ``fps``, ``seconds``, ``camera_type``, ``is_cycle``,
``smoothness_value``, ``default_fov``, ``default_transition_sec`` (and ``default_time`` for dynamic scenes).
Poses are in the dataset's world frame (nerfstudio's viewer additionally scales its scene by 10 for display and
divides it out again when writing; darenerf's viewer shows the world unscaled).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from darenerf_plugin.utils.io import atomic_write_text
from darenerf_plugin.viewer.poses import matrix_to_quat, quat_to_matrix, slerp


@dataclasses.dataclass
class Keyframe:
    """One camera placed in the viewer.

    Attributes:
        c2w: (4, 4) OpenGL camera-to-world.
        fov: vertical field of view in degrees.
        aspect: width / height.
        time: time in [0, 1] (dynamic scenes), else None.
    """

    c2w: np.ndarray
    fov: float
    aspect: float
    time: float | None = None


def _hermite(p0: np.ndarray, p1: np.ndarray, m0: np.ndarray, m1: np.ndarray, u: float) -> np.ndarray:
    u2, u3 = u * u, u * u * u
    return (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1


def _tangents(values: np.ndarray, tension: float, loop: bool) -> np.ndarray:
    """Kochanek-Bartels tangents with continuity and bias 0 (nerfstudio's splines use tcb=(tension, 0, 0)):
    m_i = (1 - tension) / 2 * (v_{i+1} - v_{i-1}); open ends use the one-sided difference."""
    n = len(values)
    m = np.zeros_like(values)
    for i in range(n):
        if loop:
            prev, nxt = values[(i - 1) % n], values[(i + 1) % n]
            m[i] = (1 - tension) / 2 * (nxt - prev)
        elif n > 1:
            prev = values[i - 1] if i > 0 else values[i]
            nxt = values[i + 1] if i < n - 1 else values[i]
            span = 2 if 0 < i < n - 1 else 1
            m[i] = (1 - tension) / span * (nxt - prev)
    return m


def interpolate(keyframes: list[Keyframe], n_frames: int, loop: bool = False, tension: float = 0.5
                ) -> list[tuple[np.ndarray, float, float | None]]:
    """``n_frames`` (c2w, fov, time) along the keyframes, frame i at ``i / n_frames`` of the path's duration (as
    nerfstudio samples it). Positions, fov and time follow a Kochanek-Bartels spline, orientations slerp between
    consecutive keyframes; every keyframe gets the same transition time."""
    if len(keyframes) < 2:
        raise ValueError("a camera path needs at least 2 keyframes")
    k = len(keyframes)
    segments = k if loop else k - 1
    pos = np.stack([kf.c2w[:3, 3] for kf in keyframes])
    scal = np.array([[kf.fov, kf.time if kf.time is not None else 0.0] for kf in keyframes])
    quats = [matrix_to_quat(kf.c2w[:3, :3]) for kf in keyframes]
    mp, ms = _tangents(pos, tension, loop), _tangents(scal, tension, loop)
    out = []
    for f in range(n_frames):
        s = f / n_frames * segments
        i = min(int(math.floor(s)), segments - 1)
        u = s - i
        j = (i + 1) % k
        p = _hermite(pos[i], pos[j], mp[i], mp[j], u)
        fov, t = _hermite(scal[i], scal[j], ms[i], ms[j], u)
        c2w = np.eye(4)
        c2w[:3, :3] = quat_to_matrix(slerp(quats[i], quats[j], u))
        c2w[:3, 3] = p
        out.append((c2w, float(fov), None if keyframes[0].time is None else float(np.clip(t, 0.0, 1.0))))
    return out


def camera_path_dict(keyframes: list[Keyframe], *, fps: float, transition_sec: float, render_width: int,
                     render_height: int, loop: bool = False, smoothness: float = 0.5) -> dict[str, Any]:
    """The nerfstudio camera-path JSON object of ``keyframes`` (see the module docstring)."""
    if fps <= 0 or transition_sec <= 0:
        raise ValueError(f"fps and transition seconds must be > 0, got {fps} and {transition_sec}")
    if render_width < 1 or render_height < 1:
        raise ValueError(f"render size must be >= 1x1, got {render_width}x{render_height}")
    dynamic = keyframes[0].time is not None if keyframes else False
    seconds = transition_sec * (len(keyframes) if loop else len(keyframes) - 1)
    frames = interpolate(keyframes, int(fps * seconds), loop, smoothness)
    aspect = render_width / render_height
    data: dict[str, Any] = {"default_fov": float(keyframes[0].fov)}
    if dynamic:
        data["default_time"] = float(keyframes[0].time)  # type: ignore[arg-type]
    data["default_transition_sec"] = float(transition_sec)
    kfs = []
    for kf in keyframes:
        entry: dict[str, Any] = {"matrix": _flat(kf.c2w), "fov": float(kf.fov), "aspect": float(kf.aspect),
                                 "override_transition_enabled": False, "override_transition_sec": None}
        if dynamic:
            entry["render_time"] = float(kf.time)  # type: ignore[arg-type]
            entry["override_time_enabled"] = True
        kfs.append(entry)
    data.update({"keyframes": kfs, "camera_type": "perspective", "render_height": int(render_height),
                 "render_width": int(render_width), "fps": float(fps), "seconds": float(seconds), "is_cycle": loop,
                 "smoothness_value": float(smoothness)})
    path = []
    for c2w, fov, t in frames:
        entry = {"camera_to_world": _flat(c2w), "fov": fov, "aspect": aspect}
        if t is not None:
            entry["render_time"] = t
        path.append(entry)
    data["camera_path"] = path
    return data


def _flat(c2w: np.ndarray) -> list[float]:
    m = np.eye(4)
    m[: c2w.shape[0], :] = c2w
    return [float(v) for v in m.reshape(-1)]  # row-major, as nerfstudio's pose.as_matrix().flatten()


def write_camera_path(path: Path, data: dict[str, Any]) -> Path:
    """Write the camera path atomically (a reader never sees a partial file)."""
    atomic_write_text(Path(path), json.dumps(data, indent=2) + "\n")
    return Path(path)
