"""nerfstudio's pose normalisation (orient, centre, scale) in NumPy float64.

nerfstudio's ``nerfstudio`` dataparser orients, centres and scales the cameras of a ``transforms.json`` before
training (``camera_utils.auto_orient_and_center_poses`` with the dataparser's ``orientation_method``,
``center_method`` and ``auto_scale_poses``), and its viewer saves camera paths in that normalised world. The
functions here follow that behaviour (nerfstudio v1.1.5) so that a path made for a scene in nerfstudio's viewer
lines up with the same scene here.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Orientation = Literal["up", "vertical", "pca", "none"]
Centre = Literal["poses", "focus", "none"]


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) turning direction ``a`` onto ``b`` (Rodrigues' formula on their cross product).

    Opposite directions have no unique rotation; nerfstudio perturbs ``a`` randomly there, we take the half turn
    about an axis orthogonal to ``a`` instead (deterministic).
    """
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1 + 1e-8:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + k + k @ k * ((1 - c) / (float(v @ v) + 1e-8))


def focus_of_attention(c2w: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """The point nearest (least squares) to the optical axes of the cameras that look towards it.

    Starts from ``initial`` (the mean camera centre) and repeats: keep the cameras whose forward axis points at
    the current estimate, solve for the point nearest their axes; until every kept camera faces the point or
    fewer than two remain (nerfstudio's ``focus_of_attention``).
    """
    dirs = -c2w[:, :3, 2]
    origins = c2w[:, :3, 3]
    focus = np.asarray(initial, dtype=np.float64)
    active = np.einsum("ij,ij->i", dirs, focus - origins) > 0
    while active.sum() > 1:
        d, o = dirs[active], origins[active]
        m = np.eye(3)[None] - d[:, :, None] * d[:, None, :]  # projection orthogonal to each axis
        mtm = np.einsum("nji,njk->nik", m, m)
        focus = np.linalg.solve(mtm.mean(0), np.einsum("nij,nj->ni", mtm, o).mean(0))
        new_active = np.einsum("ij,ij->i", dirs[active], focus - o) > 0
        if new_active.all():
            break
        idx = np.flatnonzero(active)
        active = np.zeros_like(active)
        active[idx[new_active]] = True
    return focus


def orient_and_centre(c2w: np.ndarray, orientation: Orientation = "up", centre: Centre = "poses"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Orient and centre camera-to-world poses (N, 3, 4) as nerfstudio does.

    Centre: ``poses`` = mean camera centre, ``focus`` = :func:`focus_of_attention`, ``none`` = origin.
    Orientation: ``up`` rotates the mean of the cameras' +y axes onto +z; ``vertical`` first refines that up
    direction from an SVD of the cameras' x axes (the normal of the plane they span when the cameras are spread,
    else the mean up with the dominant x direction removed); ``pca`` takes the principal axes of the centred camera
    positions (z = the least spread), flipped so the mean camera's y axis has a positive z (nerfstudio v1.1.5);
    ``none`` only translates.

    Returns:
        the new poses (N, 3, 4) and the applied transform (3, 4): ``new = transform @ [pose; 0 0 0 1]``.
    """
    c2w = np.asarray(c2w, dtype=np.float64)
    origins = c2w[:, :3, 3]
    mean = origins.mean(0)
    if centre == "poses":
        t = mean
    elif centre == "focus":
        t = focus_of_attention(c2w, mean)
    else:
        t = np.zeros(3)
    if orientation == "pca":
        diff = origins - mean
        _, vecs = np.linalg.eigh(diff.T @ diff)
        vecs = vecs[:, ::-1].copy()  # largest spread first: x, y, z(smallest)
        if np.linalg.det(vecs) < 0:
            vecs[:, 2] = -vecs[:, 2]
        # the eigenvector matrix itself is the rotation block, exactly as nerfstudio builds the transform (so
        # poses land in the same world as there)
        transform = np.concatenate([vecs, (vecs @ -t)[:, None]], axis=1)
        new = apply_transform(transform, c2w)
        if new.mean(0)[2, 1] < 0:  # the cameras' up should point up: a half turn about x (v1.1.5)
            flip = np.diag([1.0, -1.0, -1.0])
            transform = flip @ transform
            new = apply_transform(np.concatenate([flip, np.zeros((3, 1))], axis=1), new)
        return new, transform
    if orientation in ("up", "vertical"):
        up = vertical_up(c2w) if orientation == "vertical" else _unit(c2w[:, :3, 1].mean(0))
        rot = rotation_between(up, np.array([0.0, 0.0, 1.0]))
    else:
        rot = np.eye(3)
    transform = np.concatenate([rot, (rot @ -t)[:, None]], axis=1)
    return apply_transform(transform, c2w), transform


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def vertical_up(c2w: np.ndarray) -> np.ndarray:
    """nerfstudio's ``vertical`` up direction: when the cameras' x axes span a plane (a rig turning around the
    scene, held level), its normal on the side of the mean camera up; otherwise the mean up with the dominant x
    direction removed."""
    up = _unit(c2w[:, :3, 1].mean(0))
    _, s, vh = np.linalg.svd(c2w[:, :3, 0], full_matrices=False)
    if s[1] > 0.17 * np.sqrt(len(c2w)):
        v = vh[2]
        return v if float(v @ up) > 0 else -v
    return _unit(up - vh[0] * float(up @ vh[0]))


def apply_transform(transform: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """``transform`` (3, 4) applied to camera-to-world poses (N, 3, 4): rotation and centre both move."""
    r, t = transform[:, :3], transform[:, 3]
    out = np.empty_like(np.asarray(c2w, dtype=np.float64))
    out[:, :, :3] = np.einsum("ij,njk->nik", r, c2w[:, :, :3])
    out[:, :, 3] = c2w[:, :, 3] @ r.T + t
    return out


def auto_scale(c2w: np.ndarray) -> float:
    """nerfstudio's ``auto_scale_poses``: 1 / the largest absolute translation component (so cameras fit [-1, 1]^3)."""
    m = float(np.abs(c2w[:, :3, 3]).max())
    return 1.0 / m if m > 0 else 1.0
