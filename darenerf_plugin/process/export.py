"""Write a reconstructed capture as a dataset in both LLFF and nerfstudio form.

LLFF form (read by ``data_parsers/llff.py``; NeRF's / LLFF's layout)::

    OUT/images/            the registered (undistorted) images, by name
    OUT/images_2/ _4/ _8/  area-downscaled copies (factors that leave >= 16 px)
    OUT/sparse/0/          the COLMAP model (pinhole after undistortion), binary
    OUT/poses_bounds.npy   N x 17 [down, right, backwards, t, (H, W, f)] + near, far per image, as imgs2poses.py:
                           near/far = 0.1 / 99.9 percentiles of the depths of the points each image observes

nerfstudio form (read by ``data_parsers/nerfstudio.py``; as nerfstudio's ``colmap_to_json`` writes it)::

    OUT/transforms.json    camera_model OPENCV, shared fl_x fl_y cx cy w h (and k1 k2 p1 p2, zero after
                           undistortion), frames with ./images/<name> and the OpenGL camera-to-world, in COLMAP's
                           world turned by applied_transform (x, z, -y: z up as nerfstudio writes it);
                           ply_file_path sparse_pc.ply
    OUT/sparse_pc.ply      the sparse points (ASCII x y z + uint8 rgb) in that same world
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from darenerf_plugin.data import poses as P
from darenerf_plugin.data.colmap import read_colmap_model
from darenerf_plugin.data.images import downscale_area
from darenerf_plugin.utils.io import atomic_write_text
from darenerf_plugin.utils.progress import track

# nerfstudio's colmap_to_json world turn: rows (0, 2, 1) with the new row 2 negated
APPLIED_TRANSFORM = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0]])


def write_dataset(model_dir: Path, image_dir: Path, out: Path, num_downscales: int = 3) -> dict:
    """Write both forms from a COLMAP model and its images; returns a summary for the console and ``process.json``."""
    import imageio.v3 as iio
    import pycolmap

    model = read_colmap_model(model_dir)
    order = sorted(range(len(model.names)), key=lambda i: model.names[i])
    names = [model.names[i] for i in order]
    c2w = model.c2w[order]
    intr = model.intrinsics[order]

    (out / "images").mkdir(parents=True, exist_ok=True)
    for name in track(names, "copy images"):
        shutil.copyfile(image_dir / name, out / "images" / name)
    first = iio.imread(out / "images" / names[0])
    h, w = first.shape[:2]
    factors = [2**k for k in range(1, num_downscales + 1) if min(h, w) // 2**k >= 16]
    for f in factors:
        (out / f"images_{f}").mkdir(exist_ok=True)
    for name in track(names, f"downscale images x{', x'.join(map(str, factors))}" if factors else "downscale"):
        if not factors:
            break
        img = iio.imread(out / "images" / name)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        for f in factors:
            iio.imwrite(out / f"images_{f}" / (Path(name).stem + ".png"), downscale_area(img, f))

    sparse0 = out / "sparse" / "0"
    sparse0.mkdir(parents=True, exist_ok=True)
    rec = pycolmap.Reconstruction()
    rec.read(str(model_dir))
    rec.write(str(sparse0))

    # poses_bounds.npy (imgs2poses.py): LLFF rotation columns, hwf of the full-resolution images, depth bounds
    idx = {n: i for i, n in enumerate(model.names)}
    visible = [model.visible[idx[n]] for n in names]
    bounds = P.depth_percentile_bounds(model.points, c2w, visible, 0.1, 99.9)
    if np.isnan(bounds).any():
        bounds[np.isnan(bounds[:, 0])] = np.nanmin(bounds[:, 0]), np.nanmax(bounds[:, 1])
    llff = P.opengl_to_llff(c2w)
    hwf = np.stack([intr[:, 5], intr[:, 4], intr[:, 0]], -1)[:, :, None]
    rows = np.concatenate([np.concatenate([llff, hwf], axis=2).reshape(-1, 15), bounds], axis=1)
    np.save(out / "poses_bounds.npy", rows)

    # transforms.json (nerfstudio's colmap_to_json) and the sparse points
    a = P.to_homogeneous(APPLIED_TRANSFORM[None])[0]
    frames = []
    for n, m in zip(names, c2w):
        frames.append({"file_path": f"images/{n}", "transform_matrix": (a @ P.to_homogeneous(m[None])[0]).tolist(),
                       "colmap_im_id": int(model.image_ids[idx[n]])})
    fx, fy, cx, cy, cw, ch = intr[0]
    dist = model.distortion[order][0]
    meta = {"camera_model": "OPENCV", "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": int(cw), "h": int(ch),
            "k1": float(dist[0]), "k2": float(dist[1]), "p1": float(dist[2]), "p2": float(dist[3]),
            "frames": frames, "applied_transform": APPLIED_TRANSFORM.tolist(), "ply_file_path": "sparse_pc.ply"}
    atomic_write_text(out / "transforms.json", json.dumps(meta, indent=2) + "\n")
    pts = model.points @ APPLIED_TRANSFORM[:, :3].T
    colours = np.array([rec.points3D[p].color for p in sorted(rec.points3D)], dtype=np.uint8).reshape(-1, 3)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(pts)}", "property float x", "property float y",
             "property float z", "property uint8 red", "property uint8 green", "property uint8 blue", "end_header"]
    lines += [f"{p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {c[0]} {c[1]} {c[2]}" for p, c in zip(pts, colours)]
    (out / "sparse_pc.ply").write_text("\n".join(lines) + "\n")

    # forward-facing or not: the LLFF form (NDC) suits captures whose cameras all look one way
    fwd = -c2w[:, :, 2]
    mean = P.normalize(fwd.sum(0))
    spread = float(np.degrees(np.arccos(np.clip(fwd @ mean, -1, 1))).max())
    return {"images": len(names), "size": [int(cw), int(ch)], "downscales": factors, "points": int(len(pts)),
            "view_spread_deg": spread, "forward_facing": spread < 60.0}
