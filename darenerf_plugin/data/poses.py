"""Pose maths of forward-facing captures (LLFF, Plenoptic video), in NumPy float64.

Shared by the LLFF and Plenoptic parsers; every function follows NeRF's ``load_llff.py`` (Mildenhall et al.) or
LLFF's ``imgs2poses.py`` and says where it deviates. Conventions:

* ``c2w`` is camera-to-world (N, 3, 4) with OpenGL camera axes (+x right, +y up, looking down -z), as
  :class:`~darenerf_plugin.data.cameras.Cameras` wants.
* LLFF ``poses_bounds.npy`` rows hold a 3x5 matrix ``[R | t | hwf]`` flattened row-major, whose rotation columns are
  **[down, right, backwards]**, then the near and far z-depths of the image.
* COLMAP stores world-to-camera poses in OpenCV axes (+x right, +y down, looking down +z).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np

from darenerf_plugin.data.validate import check_rigid
from darenerf_plugin.errors import DataError


POSE_FIELDS = {"c2w": "pose", "focal": "focal length", "principal_point": "principal point",
               "distortion": "camera params (distortion)",
               "near_far": "near/far bounds", "scene_box": "near/far bounds (scene box after bd_factor scaling)"}
"""How LLFF-style captures (poses_bounds.npy or a COLMAP model) name the quantities that
:meth:`~darenerf_plugin.data.dataparser.DataparserOutputs.check` refuses (the error also names the image)."""


def normalize(v: np.ndarray) -> np.ndarray:
    """Unit vector(s) along the last axis."""
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def llff_to_opengl(poses: np.ndarray) -> np.ndarray:
    """LLFF [down, right, backwards] rotation columns to OpenGL [right, up, backwards].

    NeRF ``load_llff.py``: ``poses = concat([poses[:, 1:2], -poses[:, 0:1], poses[:, 2:]], 1)``, i.e. new columns =
    (old col 1, -old col 0, old col 2); translation unchanged.

    Args:
        poses: (N, 3, >=4) LLFF matrices (extra columns such as hwf are dropped).

    Returns:
        (N, 3, 4) OpenGL camera-to-world.
    """
    p = np.asarray(poses, dtype=np.float64)
    return np.concatenate([p[:, :, 1:2], -p[:, :, 0:1], p[:, :, 2:4]], axis=2)


def opengl_to_llff(c2w: np.ndarray) -> np.ndarray:
    """Inverse of :func:`llff_to_opengl`: OpenGL (N, 3, 4) to LLFF [down, right, backwards, t] (N, 3, 4)."""
    p = np.asarray(c2w, dtype=np.float64)
    return np.concatenate([-p[:, :, 1:2], p[:, :, 0:1], p[:, :, 2:4]], axis=2)


def parse_poses_bounds(array: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split an (N, 17) ``poses_bounds.npy`` array.

    Returns:
        c2w (N, 3, 4) OpenGL, hwf (N, 3) as (height, width, focal) of the full-resolution images, bounds (N, 2)
        (near, far z-depths).
    """
    mats = np.asarray(array, dtype=np.float64)[:, :15].reshape(-1, 3, 5)
    return llff_to_opengl(mats), mats[:, :, 4].copy(), np.asarray(array, dtype=np.float64)[:, 15:17].copy()


def _load_npy(path: Path, field: str) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DataError(path, field, "file is missing") from None
    except (ValueError, OSError, EOFError) as exc:
        if "pickled" in str(exc):  # numpy's word for any file without the .npy header, text included
            raise DataError(path, field, "not a NumPy .npy array file (no .npy header: text, or pickled data, "
                                         "which is never loaded)") from None
        raise DataError(path, field, f"not a readable .npy array ({exc})") from None
    if not isinstance(arr, np.ndarray):
        raise DataError(path, field, "expected a single array (not an .npz archive)")
    return arr


def load_poses_bounds(path: Path, expected_rows: int, item: str = "image") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read and validate an LLFF ``poses_bounds.npy`` (the LLFF and Plenoptic parsers read the same file).

    Args:
        path: the file.
        expected_rows: how many rows the folder's images / videos need (one per item, sorted).
        item: what a row belongs to, for the message ("image" for LLFF, "camera video" for Plenoptic).

    Returns:
        c2w (N, 3, 4) OpenGL, hwf (N, 3), bounds (N, 2), all raw (not normalised).
    """
    arr = _load_npy(path, "poses_bounds")
    if arr.ndim != 2 or arr.shape[1] != 17:
        raise DataError(path, "shape", f"expected an N x 17 array ([3x5 pose | near, far] per row), "
                                       f"got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise DataError(path, "dtype", f"expected real numbers, got {arr.dtype}")
    if arr.shape[0] != expected_rows:
        what = item + ("s" if expected_rows != 1 else "")
        raise DataError(path, "rows", f"has {arr.shape[0]} rows but the folder has {expected_rows} {what} "
                                      "(one row per item, sorted by name)")
    c2w, hwf, bounds = parse_poses_bounds(arr)
    for i in range(len(arr)):
        check_rigid(c2w[i], path, f"row {i} pose")
        if not np.all(np.isfinite(hwf[i])) or np.any(hwf[i] <= 0):
            raise DataError(path, f"row {i} hwf", f"H, W, focal must be positive, got {hwf[i].tolist()}")
        if np.any(hwf[i, :2] < 1):
            raise DataError(path, f"row {i} hwf", f"H, W must be at least one pixel, got {hwf[i, :2].tolist()}")
        if not np.all(np.isfinite(bounds[i])) or not 0 < bounds[i, 0] < bounds[i, 1]:
            raise DataError(path, f"row {i} near/far", f"need 0 < near < far, got {bounds[i].tolist()}")
    return c2w, hwf, bounds


def colmap_to_opengl_c2w(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """A COLMAP world-to-camera pose (OpenCV axes) as an OpenGL camera-to-world (3, 4).

    ``x_cam = R x_world + t`` so the camera centre is ``-R^T t`` and the camera-to-world rotation ``R^T``; OpenCV to
    OpenGL flips the camera's y and z axes (right-multiply by diag(1, -1, -1)). imgs2poses.py reaches the LLFF
    layout from the same inverse with the column order (col1, col0, -col2); composing that with
    :func:`llff_to_opengl` gives the same matrix.
    """
    r = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    out = np.empty((3, 4))
    out[:, :3] = r.T @ np.diag([1.0, -1.0, -1.0])
    out[:, 3] = -r.T @ t
    return out


def average_pose(c2w: np.ndarray) -> np.ndarray:
    """The "average" camera of NeRF's ``poses_avg`` (3, 4).

    Centre = mean camera position; z = normalised sum of the backward axes; up = sum of the y axes;
    x = normalise(up x z); y = z x x.
    """
    centre = c2w[:, :, 3].mean(0)
    z = normalize(c2w[:, :, 2].sum(0))
    up = c2w[:, :, 1].sum(0)
    x = normalize(np.cross(up, z))
    y = np.cross(z, x)
    return np.stack([x, y, z, centre], axis=1)


def to_homogeneous(m: np.ndarray) -> np.ndarray:
    """(..., 3, 4) to (..., 4, 4)."""
    bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), m.shape[:-2] + (1, 4))
    return np.concatenate([m, bottom], axis=-2)


@dataclasses.dataclass(frozen=True)
class ForwardFacingNormalization:
    """The similarity applied to a forward-facing capture: ``x_new = A^-1 (scale * x_old)`` for world points, where
    ``A`` is the average pose of the scaled cameras.

    Attributes:
        transform: (4, 4) homogeneous map of world points to normalised world points (``A^-1 @ diag(s, s, s, 1)``).
        scale: the bd_factor scale ``1 / (min(near) * bd_factor)``.
    """

    transform: np.ndarray
    scale: float


MAX_SCALED_EXTENT = 1e15
"""Largest coordinate the forward-facing normalisation may produce: its squares (ray-box tests, norms, NDC) stay
finite in float32, whose range ends at 3.4e38."""


def check_scalable(c2w: np.ndarray, bounds: np.ndarray, bd_factor: float,
                   near_field: Callable[[int], tuple[Path, str]]) -> None:
    """Refuse a near bound so small against the scene's extent (its farthest bound or camera coordinate) that
    :func:`normalize_forward_facing`'s scale ``1 / (near * bd_factor)`` would carry the scene past
    :data:`MAX_SCALED_EXTENT` (a near bound of 1e-300 beside translations of order 1 overflows every norm after
    it); ``near_field(row)`` is the (file, field) naming that row's near bound."""
    near = float(np.min(bounds))
    extent = max(float(np.abs(np.asarray(c2w)[:, :, 3]).max()), float(np.max(bounds)))
    if near > 0 and extent / MAX_SCALED_EXTENT < near * bd_factor:
        return
    row = int(np.argmin(np.asarray(bounds)[:, 0]))
    raise DataError(*near_field(row), f"near bound {bounds[row, 0]:.3g} is too small for the scene's extent "
                                      f"{extent:.3g} (its farthest bound or camera coordinate): scaling it to 1 / "
                                      "bd_factor takes the scene past float32's range")


def normalize_forward_facing(
    c2w: np.ndarray, bounds: np.ndarray, bd_factor: float = 0.75, recenter: bool = True
) -> tuple[np.ndarray, np.ndarray, ForwardFacingNormalization]:
    """NeRF's LLFF preprocessing: bd_factor scaling, then recentring on the average pose.

    1. ``s = 1 / (min(bounds) * bd_factor)``; translations and bounds are multiplied by ``s``, so the nearest depth of
       the capture becomes ``1 / bd_factor`` (1.333 for 0.75, in front of the NDC near plane at 1).
    2. Every pose is left-multiplied by the inverse of :func:`average_pose` (``recenter_poses``), so the average
       camera sits at the origin looking down -z, which the NDC warp assumes.

    HexPlane's Plenoptic loader does the same (scale by ``near_fars.min() * 0.75``, then ``center_poses``); K-Planes
    uses near_scaling 0.95 (DyNeRF) / 0.89 (LLFF) instead of 0.75 (pass ``bd_factor`` to follow it).

    Args:
        c2w: (N, 3, 4) OpenGL camera-to-world.
        bounds: (N, 2) near/far z-depths in the same units.
        bd_factor: the margin factor (NeRF and HexPlane: 0.75).
        recenter: recentre on the average pose (NeRF's default).

    Returns:
        c2w (N, 3, 4) and bounds (N, 2) normalised, and the applied :class:`ForwardFacingNormalization`.
    """
    near = float(np.min(bounds))
    if not near > 0:
        raise ValueError(f"the nearest bound must be positive, got {near}")
    s = 1.0 / (near * bd_factor)
    poses = np.array(c2w, dtype=np.float64, copy=True)
    poses[:, :, 3] *= s
    out_bounds = np.asarray(bounds, dtype=np.float64) * s
    world = np.diag([s, s, s, 1.0])
    if recenter:
        inv_avg = np.linalg.inv(to_homogeneous(average_pose(poses)))
        poses = (inv_avg[None] @ to_homogeneous(poses))[:, :3, :]
        world = inv_avg @ world
    return poses, out_bounds, ForwardFacingNormalization(transform=world, scale=s)


def depth_percentile_bounds(
    points: np.ndarray, c2w: np.ndarray, visible: list[np.ndarray], low: float = 0.1, high: float = 99.9
) -> np.ndarray:
    """Per-image near/far from the z-depths of the 3D points each image observes (LLFF ``imgs2poses.py``).

    ``imgs2poses`` takes ``zvals = sum(-(pts - c) * back)`` (depth along the camera's forward axis) and, for each
    image, the 0.1 and 99.9 percentiles (NumPy linear interpolation) of the depths of the points that image sees.

    Args:
        points: (P, 3) world points.
        c2w: (N, 3, 4) OpenGL camera-to-world (the backward axis is column 2).
        visible: per image, the indices into ``points`` it observes.
        low, high: percentiles.

    Returns:
        (N, 2) near/far; rows of images that observe no point are NaN (the caller decides).
    """
    out = np.full((len(c2w), 2), np.nan)
    for i, idx in enumerate(visible):
        if len(idx) == 0:
            continue
        rel = points[idx] - c2w[i, :, 3]
        z = -(rel @ c2w[i, :, 2])
        out[i] = np.percentile(z, low), np.percentile(z, high)
    return out


WORLD_FAR_SCALE = 1.1
"""Default multiplier on the far depth bound of a forward-facing capture rendered without NDC. The far bounds
record the farthest surface the cameras saw (LLFF's imgs2poses.py: the 99.9th percentile of each camera's point
depths, so up to 0.1 % of them lie beyond), so at 1 that surface lies on the box's far face, in the last texels of
every plane with a depth axis; NDC, the other ray space of these captures, reaches to infinity. 1.1 was measured
on the two shared video rigs, three seeds each, both methods (BENCHMARKS.md, "Video rigs: the box's far face")."""


def world_depth_range(bounds: np.ndarray, far_scale: float = 1.0) -> tuple[float, float]:
    """Near and far z-depths of a forward-facing capture rendered without NDC: NeRF's near = 0.9 min(bounds) and
    far = max(bounds), the far one times ``far_scale``.

    Depth bounds are the extremes of what the cameras saw (LLFF's imgs2poses.py: the 99.9th percentile of the
    points' depths), so the farthest surface lies on the far face of the box built from them; ``far_scale`` > 1
    moves that face behind it.
    """
    return 0.9 * float(bounds.min()), float(bounds.max()) * far_scale


def world_box_note(near: float, far: float, far_scale: float) -> tuple[str, str]:
    """The components.json entry (choice, why) of the world-space box from :func:`world_depth_range`."""
    where = "on its far face" if far_scale == 1 else "inside it"
    return (f"around every camera frustum, z-depth {near:.3g} to {far:.3g}",
            f"near 0.9 x the nearest depth bound, far {far_scale:g} x the farthest (--dataparser.world-far-scale): "
            f"the farthest surface the bounds record lies {where}")


def frustum_box(c2w: np.ndarray, fx: np.ndarray, fy: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                width: int, height: int, near: float, far: float) -> np.ndarray:
    """Axis-aligned box (2, 3) around every camera frustum between z-depths ``near`` and ``far``.

    A world-space scene box for forward-facing captures rendered without NDC: it holds everything any camera can
    see between its depth bounds (the image corners at both depths, and the camera centres).
    """
    corners = np.array([[0.0, 0.0], [width, 0.0], [0.0, height], [width, height]])
    pts = [c2w[:, :, 3]]
    for depth in (near, far):
        x = (corners[None, :, 0] - cx[:, None]) / fx[:, None] * depth
        y = -(corners[None, :, 1] - cy[:, None]) / fy[:, None] * depth
        cam = np.stack([x, y, np.full_like(x, -depth)], axis=-1)  # (N, 4, 3) OpenGL camera space
        pts.append((np.einsum("nij,nkj->nki", c2w[:, :, :3], cam) + c2w[:, None, :, 3]).reshape(-1, 3))
    allp = np.concatenate(pts)
    return np.stack([allp.min(0), allp.max(0)])


def max_ray_length_factor(fx: np.ndarray, fy: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                          width: int, height: int) -> float:
    """The largest ratio ray length / z-depth over the image corners (a ray through a corner travels
    ``depth * sqrt(1 + x^2 + y^2)`` to reach z-depth ``depth``), to turn far z-depths into far ray distances."""
    xs = np.stack([cx / fx, (width - cx) / fx], -1).max(-1)
    ys = np.stack([cy / fy, (height - cy) / fy], -1).max(-1)
    return float(np.sqrt(1.0 + xs**2 + ys**2).max())


def spiral_path(c2w: np.ndarray, bounds: np.ndarray, n_views: int = 120, n_rotations: int = 2,
                z_rate: float = 0.5, bd_factor: float = 0.75) -> np.ndarray:
    """NeRF's LLFF render path (``render_path_spiral``) around the average pose of normalised cameras.

    Focus depth ``1 / ((1 - dt) / close + dt / inf)`` with dt = 0.75, close = 0.9 min(bounds), inf = 5 max(bounds)
    (NeRF's "reasonable" depths); radii = 90th percentile of |t|; the camera looks at the focus point.

    Returns:
        (n_views, 3, 4) OpenGL camera-to-world.
    """
    avg = average_pose(c2w)
    up = normalize(c2w[:, :, 1].sum(0))
    close, inf = float(bounds.min()) * 0.9, float(bounds.max()) * 5.0
    dt = bd_factor
    focal = 1.0 / ((1.0 - dt) / close + dt / inf)
    rads = np.percentile(np.abs(c2w[:, :, 3]), 90, axis=0)
    out = []
    for theta in np.linspace(0.0, 2.0 * np.pi * n_rotations, n_views + 1)[:-1]:
        offset = np.array([np.cos(theta), -np.sin(theta), -np.sin(theta * z_rate)]) * rads
        centre = avg[:, :3] @ offset + avg[:, 3]
        z = normalize(centre - (avg[:, :3] @ np.array([0.0, 0.0, -focal]) + avg[:, 3]))
        x = normalize(np.cross(up, z))
        y = np.cross(z, x)
        out.append(np.stack([x, y, z, centre], axis=1))
    return np.stack(out)
