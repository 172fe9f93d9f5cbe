"""Camera paths for novel-view videos: nerfstudio's camera-path JSON, and spiral / orbit / interpolated paths.

Poses are camera-to-world in OpenGL axes in the run's world (the world its dataparser produced: for the nerfstudio
format the same normalised world nerfstudio's viewer saves paths in; NDC scenes: the world before the NDC warp).

nerfstudio camera-path JSON (``nerfstudio/cameras/camera_paths.py`` ``get_path_from_json``, ``scripts/render.py``;
the viewer's ``render_panel.py`` writes it)::

    {"render_width": W, "render_height": H, "seconds": S, "camera_type": "perspective", "fps": F,
     "camera_path": [{"camera_to_world": [16 numbers, row-major 4x4], "fov": vertical degrees, "aspect": a,
                      "render_time"?: t}, ...],
     "keyframes": [...], ...}

As ns-render: fx = fy = (H / 2) / tan(fov / 2), principal point at the image centre, frame rate = entries /
seconds; ``render_time`` on every entry or on none.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from darenerf_plugin.data import poses as P
from darenerf_plugin.data.orient import focus_of_attention, vertical_up
from darenerf_plugin.data.validate import check_rigid
from darenerf_plugin.errors import DataError


@dataclasses.dataclass
class CameraPath:
    """N render cameras of one size.

    Attributes:
        c2w: (N, 3, 4) OpenGL camera-to-world.
        fx, fy, cx, cy: (N,) intrinsics in pixels of the render size.
        width, height: render size.
        times: (N,) times in [0, 1] the path carries (camera-path ``render_time``, interpolated test times), or None.
        fps: frame rate the path asks for, or None.
        notes: what was read or made, for the console.
    """

    c2w: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    width: int
    height: int
    times: np.ndarray | None = None
    fps: float | None = None
    notes: list[str] = dataclasses.field(default_factory=list)

    def __len__(self) -> int:
        return len(self.c2w)


def _number(value: object, path: Path, field: str, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise DataError(path, field, f"expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise DataError(path, field, f"must be positive, got {value}")
    return float(value)


def read_camera_path(path: Path) -> CameraPath:
    """Read a nerfstudio camera-path JSON (as nerfstudio's viewer writes it)."""
    try:
        meta = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DataError(path, None, "camera path file is missing") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(path, None, f"not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise DataError(path, None, "top level must be a JSON object")
    cam_type = str(meta.get("camera_type", "perspective")).lower()
    if cam_type not in ("perspective", "pinhole"):
        raise DataError(path, "camera_type", f"{meta['camera_type']!r} cameras are not supported (perspective are)")
    w = meta.get("render_width")
    h = meta.get("render_height")
    for key, v in (("render_width", w), ("render_height", h)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise DataError(path, key, f"expected a positive integer, got {v!r}")
    entries = meta.get("camera_path")
    if not isinstance(entries, list) or not entries:
        hint = " (the file has keyframes only: save the path from the viewer's render panel)" \
            if meta.get("keyframes") else ""
        raise DataError(path, "camera_path", f"missing or empty{hint}")
    c2w, fov, times = [], [], []
    for i, e in enumerate(entries):
        where = f"camera_path[{i}]"
        if not isinstance(e, dict):
            raise DataError(path, where, "each entry must be an object")
        try:
            m = np.asarray(e.get("camera_to_world"), dtype=np.float64)
        except (TypeError, ValueError):
            raise DataError(path, f"{where}.camera_to_world", "not an array of numbers") from None
        if m.size != 16:
            raise DataError(path, f"{where}.camera_to_world", f"expected 16 numbers (row-major 4x4), got {m.size}")
        m = m.reshape(4, 4)
        # a rigid motion, as every dataparser requires of its poses: a scale, shear or projective last row would
        # silently bend the rays
        check_rigid(m, path, f"{where}.camera_to_world")
        c2w.append(m[:3, :4])
        f = _number(e.get("fov"), path, f"{where}.fov")
        if not f < 180:
            raise DataError(path, f"{where}.fov", f"must be below 180 degrees, got {f}")
        fov.append(f)
        if "render_time" in e:
            t = _number(e["render_time"], path, f"{where}.render_time", positive=False)
            if not 0 <= t <= 1:
                raise DataError(path, f"{where}.render_time", f"must be in [0, 1], got {t}")
            times.append(t)
    n = len(entries)
    _check_all_or_none(entries, "render_time", path)
    focal = (h / 2) / np.tan(np.radians(np.array(fov)) / 2)
    fps = None
    if "seconds" in meta:
        fps = n / _number(meta["seconds"], path, "seconds")
    elif "fps" in meta:
        fps = _number(meta["fps"], path, "fps")
    notes = [f"{n} cameras from {path}"]
    if "crop" in meta and meta["crop"]:
        notes.append("the path's crop box is ignored")
    return CameraPath(c2w=np.stack(c2w), fx=focal, fy=focal.copy(), cx=np.full(n, w / 2), cy=np.full(n, h / 2),
                      width=w, height=h, times=np.array(times) if times else None, fps=fps, notes=notes)


def _check_all_or_none(entries: list[dict], key: str, path: Path) -> None:
    """``key`` on every camera-path entry or on none: a path timed at some cameras only says nothing of the others'
    times, and replacing its times by a sweep would render another path than the one saved."""
    has = [key in e for e in entries]
    if any(has) and not all(has):
        i, j = has.index(False), has.index(True)
        raise DataError(path, f"camera_path[{i}].{key}", f"missing while camera_path[{j}] has one: give every "
                                                         f"camera a {key}, or none")


def write_camera_path(path: CameraPath, file: Path, seconds: float | None = None) -> None:
    """Write ``path`` as nerfstudio camera-path JSON (readable by ns-render and by :func:`read_camera_path`)."""
    n = len(path)
    seconds = seconds if seconds is not None else n / (path.fps or 30.0)
    entries = []
    for i in range(n):
        m = np.concatenate([path.c2w[i], [[0.0, 0.0, 0.0, 1.0]]])
        e = {"camera_to_world": m.reshape(-1).tolist(),
             "fov": float(np.degrees(2 * np.arctan(path.height / 2 / path.fy[i]))),
             "aspect": path.width / path.height}
        if path.times is not None:
            e["render_time"] = float(path.times[i])
        entries.append(e)
    meta = {"camera_type": "perspective", "render_width": path.width, "render_height": path.height,
            "seconds": seconds, "fps": n / seconds, "camera_path": entries}
    Path(file).parent.mkdir(parents=True, exist_ok=True)
    Path(file).write_text(json.dumps(meta, indent=1) + "\n")


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """OpenGL camera-to-world (3, 4) at ``eye`` looking at ``target`` with ``up`` roughly up."""
    back = P.normalize(eye - target)
    right = P.normalize(np.cross(up, back))
    return np.stack([right, np.cross(back, right), back, eye], axis=1)


def _intrinsics(fx: float, fy: float, width: int, height: int, n: int) -> dict:
    return dict(fx=np.full(n, fx), fy=np.full(n, fy), cx=np.full(n, width / 2), cy=np.full(n, height / 2),
                width=width, height=height)


def spiral(c2w: np.ndarray, frames: int, focus_depth: float, fx: float, fy: float, width: int, height: int,
           rotations: int = 2, z_rate: float = 0.5) -> CameraPath:
    """NeRF's LLFF spiral (``render_path_spiral``) around the average camera, in any world.

    The cameras are expressed in the frame of their average pose (:func:`~darenerf_plugin.data.poses.average_pose`),
    where NeRF's recipe applies (radii = 90th percentile of |offset| per axis, the camera looks at the point
    ``focus_depth`` in front of the average camera), and mapped back. On recentred LLFF cameras this is exactly
    :func:`~darenerf_plugin.data.poses.spiral_path`.
    """
    avg = P.to_homogeneous(P.average_pose(c2w))
    local = (np.linalg.inv(avg)[None] @ P.to_homogeneous(c2w))[:, :3]
    up = P.normalize(local[:, :, 1].sum(0))
    rads = np.percentile(np.abs(local[:, :, 3]), 90, axis=0)
    target = np.array([0.0, 0.0, -focus_depth])
    out = []
    for theta in np.linspace(0.0, 2.0 * np.pi * rotations, frames + 1)[:-1]:
        centre = np.array([np.cos(theta), -np.sin(theta), -np.sin(theta * z_rate)]) * rads
        out.append(avg[:3] @ P.to_homogeneous(look_at(centre, target, up)[None])[0])
    return CameraPath(c2w=np.stack(out), **_intrinsics(fx, fy, width, height, frames),
                      notes=[f"spiral of {frames} frames ({rotations} turns) focused {focus_depth:.3g} in front of "
                             "the average camera"])


def llff_focus_depth(bounds: np.ndarray, dt: float = 0.75) -> float:
    """NeRF's spiral focus depth from the near/far bounds: 1 / ((1 - dt) / (0.9 near) + dt / (5 far))."""
    close, inf = float(bounds.min()) * 0.9, float(bounds.max()) * 5.0
    return 1.0 / ((1.0 - dt) / close + dt / inf)


def orbit(c2w: np.ndarray, frames: int, centre: np.ndarray, fx: float, fy: float, width: int, height: int
          ) -> CameraPath:
    """One turn around ``centre`` about the cameras' vertical (nerfstudio's ``vertical`` up: the normal of the plane
    their x axes span, else their mean up), at their mean height and mean distance from that axis, starting at the
    first camera's azimuth and looking at ``centre``."""
    up = vertical_up(c2w)
    rel = c2w[:, :, 3] - centre
    height_ = float((rel @ up).mean())
    flat = rel - np.outer(rel @ up, up)
    radius = float(np.linalg.norm(flat, axis=1).mean())
    e1 = P.normalize(flat[0]) if np.linalg.norm(flat[0]) > 1e-9 else P.normalize(np.cross(up, [1.0, 0.0, 0.0]))
    e2 = np.cross(up, e1)
    out = []
    for theta in np.linspace(0.0, 2.0 * np.pi, frames + 1)[:-1]:
        eye = centre + radius * (np.cos(theta) * e1 + np.sin(theta) * e2) + height_ * up
        out.append(look_at(eye, centre, up))
    return CameraPath(c2w=np.stack(out), **_intrinsics(fx, fy, width, height, frames),
                      notes=[f"orbit of {frames} frames, radius {radius:.3g}, around {np.round(centre, 3).tolist()}"])


def orbit_centre(c2w: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Where an orbit turns: the point the cameras look at (nerfstudio's focus of attention), or the scene box centre
    when fewer than two cameras face a common point."""
    mean = c2w[:, :, 3].mean(0)
    focus = focus_of_attention(c2w, mean)
    facing = np.einsum("ij,ij->i", -c2w[:, :, 2], focus - c2w[:, :, 3]) > 0
    return focus if facing.sum() >= 2 else box.mean(0)


def interpolate(c2w: np.ndarray, fx: np.ndarray, fy: np.ndarray, frames: int, width: int, height: int,
                src_size: tuple[int, int], times: np.ndarray | None = None) -> CameraPath:
    """A path through the given cameras in order (nerfstudio's ``interpolate``): positions, focal lengths and times
    linearly, rotations by spherical linear interpolation, ``frames`` in total over the transitions."""
    from scipy.spatial.transform import Rotation, Slerp

    n = len(c2w)
    if n < 2:
        raise ValueError("interpolation needs at least two cameras")
    u = np.linspace(0.0, n - 1, frames)
    slerp = Slerp(np.arange(n), Rotation.from_matrix(c2w[:, :, :3]))
    rot = slerp(u).as_matrix()
    pos = np.stack([np.interp(u, np.arange(n), c2w[:, k, 3]) for k in range(3)], -1)
    sx, sy = width / src_size[0], height / src_size[1]
    out_fx = np.interp(u, np.arange(n), fx) * sx
    out_fy = np.interp(u, np.arange(n), fy) * sy
    return CameraPath(c2w=np.concatenate([rot, pos[:, :, None]], axis=2), fx=out_fx, fy=out_fy,
                      cx=np.full(frames, width / 2), cy=np.full(frames, height / 2), width=width, height=height,
                      times=None if times is None else np.interp(u, np.arange(n), times),
                      notes=[f"{frames} frames interpolated through {n} cameras"])


def resized(path: CameraPath, width: int, height: int) -> CameraPath:
    """The same path rendered at another size (intrinsics scaled)."""
    sx, sy = width / path.width, height / path.height
    return dataclasses.replace(path, fx=path.fx * sx, fy=path.fy * sy, cx=path.cx * sx, cy=path.cy * sy,
                               width=width, height=height)
