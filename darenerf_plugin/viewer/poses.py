"""Pose conversions between the viewer's cameras and ours.

viser describes a camera by a quaternion ``wxyz`` and a position in OpenCV axes (+x right, +y down, looks down
+z); our cameras (and nerfstudio's camera paths) are camera-to-world matrices in OpenGL axes (+y up, looks down
-z). The two differ by a rotation of pi about the camera's x axis.
"""

from __future__ import annotations

import math

import numpy as np

# camera-frame change OpenCV <-> OpenGL (its own inverse)
CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (w, x, y, z) (normalised first)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method: divide by the largest term)."""
    m = np.asarray(rot, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def viewer_to_c2w(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    """OpenGL camera-to-world (4, 4) of a viewer camera (OpenCV quaternion + position)."""
    c2w = np.eye(4)
    c2w[:3, :3] = quat_to_matrix(wxyz) @ CV_TO_GL
    c2w[:3, 3] = np.asarray(position, dtype=np.float64)
    return c2w


def c2w_to_viewer(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The viewer's (wxyz, position) of an OpenGL camera-to-world (3, 4) or (4, 4)."""
    c2w = np.asarray(c2w, dtype=np.float64)
    return matrix_to_quat(c2w[:3, :3] @ CV_TO_GL), c2w[:3, 3].copy()


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions along the shorter arc."""
    q0, q1 = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: normalised lerp avoids dividing by sin(~0)
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(min(dot, 1.0))
    return (math.sin((1 - u) * theta) * q0 + math.sin(u * theta) * q1) / math.sin(theta)


def vertical_fov(fy: float, height: float) -> float:
    """Vertical field of view (radians) of a pinhole camera with focal ``fy`` pixels and ``height`` rows."""
    return 2.0 * math.atan(0.5 * height / fy)
