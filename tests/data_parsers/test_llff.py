"""LLFF parser: the shelf scene against its true cameras (COLMAP and poses_bounds routes), COLMAP models written with
pycolmap in tmp_path (bin / txt, 3.x / 4.x layouts, every supported camera model), and every bad layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.data import poses as P
from darenerf_plugin.data_parsers.llff import LLFFDataParserConfig, detect
from darenerf_plugin.errors import DataError, RunWarning
from darenerf_plugin.kernels.rays import ndc_rays, pixel_rays

pycolmap = pytest.importorskip("pycolmap")

W, H = 16, 12


def parse(path: Path, split: str = "train", **kw):
    return LLFFDataParserConfig(data=path, **kw).setup().get_outputs(split)


# ------------------------------------------------------------------------------------------------ fixtures
def look_at(eye: np.ndarray, target: np.ndarray, up=np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """OpenGL camera-to-world (3, 4) looking from eye to target."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    return np.stack([right, np.cross(right, fwd), -fwd, eye], axis=1)


def make_rig(n: int = 10, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Forward-facing cameras on a jittered 5 x 2 grid at y = -4 looking at +y (as the shelf rig), and 300 points
    on a textured wall / floor in front of them."""
    rng = np.random.default_rng(seed)
    c2w = []
    for i in range(n):
        eye = np.array([-0.6 + 0.3 * (i % 5), -4.0, 0.2 * (i // 5)]) + rng.normal(0, 0.02, 3)
        c2w.append(look_at(eye, np.array([0.0, 0.0, 0.2]) + rng.normal(0, 0.05, 3)))
    pts = np.concatenate([rng.uniform([-1.5, 0.5, -0.5], [1.5, 1.5, 1.0], (200, 3)),
                          rng.uniform([-1.5, -2.0, -0.6], [1.5, 1.0, -0.5], (100, 3))])
    return np.stack(c2w), pts


def opencv_w2c(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = c2w[:, :3] @ np.diag([1.0, -1.0, -1.0])  # OpenGL -> OpenCV camera axes
    return r.T, -r.T @ c2w[:, 3]


def write_images(folder: Path, names: list[str], size=(W, H), seed: int = 0) -> None:
    import imageio.v3 as iio

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for name in names:
        iio.imwrite(folder / name, rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8))


def projections(c2w: np.ndarray, pts: np.ndarray, f: float) -> tuple[list[list[int]], list[np.ndarray]]:
    """Per image, the visible point indices and their pinhole pixels; depths are OpenCV z = (R p + t)_z."""
    vis, uvs = [], []
    for m in c2w:
        r, t = opencv_w2c(m)
        xc = pts @ r.T + t
        u = f * xc[:, 0] / xc[:, 2] + W / 2
        v = f * xc[:, 1] / xc[:, 2] + H / 2
        ok = (xc[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        vis.append(list(np.nonzero(ok)[0]))
        uvs.append(np.stack([u, v], -1))
    return vis, uvs


def write_colmap(model_dir: Path, c2w: np.ndarray, pts: np.ndarray, names: list[str], model: str = "PINHOLE",
                 params: list[float] | None = None, text: bool = False, layout: str = "4.x") -> None:
    """A COLMAP model written by pycolmap (4.x layout with rigs/frames; "3.x" deletes those files)."""
    f = 14.0
    params = params if params is not None else [f, f, W / 2, H / 2]
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(camera_id=1, model=model, width=W, height=H, params=params))
    vis, uvs = projections(c2w, pts, f)
    slots: dict[int, list[tuple[int, int]]] = {}
    for i, (m, name) in enumerate(zip(c2w, names)):
        img = pycolmap.Image(name=name, camera_id=1, image_id=i + 1)
        img.points2D = pycolmap.Point2DList([pycolmap.Point2D(uvs[i][k]) for k in vis[i]])
        for j, k in enumerate(vis[i]):
            slots.setdefault(k, []).append((i + 1, j))
        r, t = opencv_w2c(m)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(r), t))
    for k, obs in sorted(slots.items()):
        track = pycolmap.Track()
        for image_id, idx in obs:
            track.add_element(image_id, idx)
        rec.add_point3D(pts[k], track, np.array([128, 128, 128], np.uint8))
    model_dir.mkdir(parents=True, exist_ok=True)
    (rec.write_text if text else rec.write)(str(model_dir))
    if layout == "3.x":
        for stem in ("rigs", "frames"):
            for ext in ("bin", "txt"):
                (model_dir / f"{stem}.{ext}").unlink(missing_ok=True)


def write_poses_bounds(path: Path, c2w: np.ndarray, bounds: np.ndarray, hwf=(H, W, 14.0)) -> None:
    """LLFF rows written from first principles: columns [down, right, backwards] = [-up, right, back]."""
    rows = []
    for m, b in zip(c2w, bounds):
        mat = np.stack([-m[:, 1], m[:, 0], m[:, 2], m[:, 3], np.array(hwf, float)], axis=1)
        rows.append(np.concatenate([mat.reshape(-1), b]))
    np.save(path, np.array(rows))


def expected_bounds(c2w: np.ndarray, pts: np.ndarray) -> np.ndarray:
    vis, _ = projections(c2w, pts, 14.0)
    out = []
    for m, v in zip(c2w, vis):
        r, t = opencv_w2c(m)
        z = (pts[v] @ r.T + t)[:, 2]
        out.append((np.percentile(z, 0.1), np.percentile(z, 99.9)))
    return np.array(out)


@pytest.fixture
def scene(tmp_path: Path) -> dict:
    """A 10-image LLFF folder with a COLMAP binary model and a poses_bounds.npy from the same true cameras."""
    c2w, pts = make_rig()
    names = [f"img{i:03d}.png" for i in range(len(c2w))]
    root = tmp_path / "scene"
    write_images(root / "images", names)
    write_colmap(root / "sparse" / "0", c2w, pts, names)
    bounds = expected_bounds(c2w, pts)
    write_poses_bounds(root / "poses_bounds.npy", c2w, bounds)
    return {"root": root, "c2w": c2w, "pts": pts, "names": names, "bounds": bounds}


def normalised_truth(meta: dict, c2w: np.ndarray) -> np.ndarray:
    """The true cameras mapped by the parser's reported similarity transform."""
    t = np.asarray(meta["transform"])
    rot = t[:3, :3] / meta["scale"]
    centres = c2w[:, :, 3] @ t[:3, :3].T + t[:3, 3]
    return np.concatenate([np.einsum("ij,njk->nik", rot, c2w[:, :, :3]), centres[:, :, None]], axis=2)


# ------------------------------------------------------------------------------------------------ pose maths
def test_llff_column_fix_round_trip_and_golden():
    # an LLFF matrix with columns [down, right, back] for a camera looking along -z with y up
    llff = np.array([[[0.0, 1.0, 0.0, 1.0], [-1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0]]])
    gl = P.llff_to_opengl(llff)
    np.testing.assert_array_equal(gl[0], np.array([[1.0, 0, 0, 1], [0, 1.0, 0, 2], [0, 0, 1.0, 3]]))
    np.testing.assert_array_equal(P.opengl_to_llff(gl), llff)


def test_colmap_pose_conversion_golden():
    # camera at (1, 2, 3) looking along world +y with z up: OpenCV x = world x, y = -z, z = +y
    r = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    c = np.array([1.0, 2.0, 3.0])
    m = P.colmap_to_opengl_c2w(r, -r @ c)
    np.testing.assert_allclose(m[:, 3], c)
    np.testing.assert_allclose(m[:, 0], [1, 0, 0])  # right
    np.testing.assert_allclose(m[:, 1], [0, 0, 1])  # up
    np.testing.assert_allclose(m[:, 2], [0, -1, 0])  # backwards (the camera looks along +y)


def test_normalisation_puts_average_camera_at_origin_and_scales_nearest_depth():
    c2w, _ = make_rig()
    bounds = np.tile([[2.0, 9.0]], (len(c2w), 1))
    bounds[3] = [1.6, 7.0]
    out, b, norm = P.normalize_forward_facing(c2w, bounds)
    assert norm.scale == pytest.approx(1 / (1.6 * 0.75))
    assert b.min() == pytest.approx(1 / 0.75)
    avg = P.average_pose(out)
    np.testing.assert_allclose(avg, np.eye(3, 4), atol=1e-12)


def test_spiral_render_path_looks_at_the_focus_depth():
    c2w, _ = make_rig()
    bounds = np.tile([[2.0, 9.0]], (len(c2w), 1))
    poses, b, _ = P.normalize_forward_facing(c2w, bounds)
    path = P.spiral_path(poses, b, n_views=12)
    assert path.shape == (12, 3, 4)
    r = path[:, :, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", r, r), np.broadcast_to(np.eye(3), (12, 3, 3)), atol=1e-12)
    # NeRF's focus depth 1 / ((1 - 0.75) / (0.9 min b) + 0.75 / (5 max b)) in front of the average camera (origin)
    focus = 1 / (0.25 / (0.9 * b.min()) + 0.75 / (5 * b.max()))
    target = np.array([0.0, 0.0, -focus])
    to_target = target - path[:, :, 3]
    np.testing.assert_allclose(-path[:, :, 2], to_target / np.linalg.norm(to_target, axis=1, keepdims=True),
                               atol=1e-9)


# ------------------------------------------------------------------------------------------------ tmp scenes
@pytest.mark.parametrize("source", ["colmap", "poses_bounds"])
def test_cameras_match_truth_through_the_reported_transform(scene, source):
    out = parse(scene["root"], pose_source=source, holdout_every=0)
    train_test = np.sort(np.concatenate([out.metadata["split_indices"],
                                         parse(scene["root"], "test", pose_source=source, holdout_every=0)
                                         .metadata["split_indices"]]))
    np.testing.assert_array_equal(train_test, np.arange(10))
    truth = normalised_truth(out.metadata, scene["c2w"])[out.metadata["split_indices"]]
    np.testing.assert_allclose(out.cameras.c2w.numpy(), truth, atol=2e-6)
    np.testing.assert_allclose(out.metadata["raw_bounds"], scene["bounds"], rtol=1e-9)
    torch.testing.assert_close(out.cameras.fx, torch.full((9,), 14.0))
    torch.testing.assert_close(out.cameras.cx, torch.full((9,), 8.0))
    assert out.cameras.distortion is None and out.forward_facing and out.family == "llff"


@pytest.mark.parametrize(("text", "layout"), [(False, "3.x"), (True, "4.x"), (True, "3.x")])
def test_text_and_colmap3_layouts_read_the_same(scene, tmp_path, text, layout):
    root = scene["root"]
    model = root / "sparse" / "0"
    for p in model.iterdir():
        p.unlink()
    write_colmap(model, scene["c2w"], scene["pts"], scene["names"], text=text, layout=layout)
    assert sorted(p.suffix for p in model.iterdir()) == [".txt" if text else ".bin"] * (3 if layout == "3.x" else 5)
    out = parse(root, pose_source="colmap")
    truth = normalised_truth(out.metadata, scene["c2w"])[out.metadata["split_indices"]]
    np.testing.assert_allclose(out.cameras.c2w.numpy(), truth, atol=2e-6)


def test_auto_prefers_colmap_and_falls_back_to_poses_bounds(scene):
    assert parse(scene["root"]).metadata["pose_source"] == "colmap"
    for p in (scene["root"] / "sparse" / "0").iterdir():
        p.unlink()
    (scene["root"] / "sparse" / "0").rmdir()
    assert parse(scene["root"]).metadata["pose_source"] == "poses_bounds"


@pytest.mark.parametrize(("model", "params", "intr", "dist"), [
    ("SIMPLE_PINHOLE", [14.0, 7.5, 6.5], (14, 14, 7.5, 6.5), None),
    ("PINHOLE", [14.0, 15.0, 7.5, 6.5], (14, 15, 7.5, 6.5), None),
    ("SIMPLE_RADIAL", [14.0, 8.0, 6.0, 0.05], (14, 14, 8, 6), (0.05, 0, 0, 0)),
    ("RADIAL", [14.0, 8.0, 6.0, 0.05, -0.02], (14, 14, 8, 6), (0.05, -0.02, 0, 0)),
    ("OPENCV", [14.0, 15.0, 8.0, 6.0, 0.05, -0.02, 0.003, -0.004], (14, 15, 8, 6), (0.05, -0.02, 0.003, -0.004)),
])
def test_camera_models_map_intrinsics_and_distortion(scene, model, params, intr, dist):
    write_colmap(scene["root"] / "sparse" / "0", scene["c2w"], scene["pts"], scene["names"], model=model, params=params)
    out = parse(scene["root"], pose_source="colmap")
    cams = out.cameras
    got = torch.stack([cams.fx[0], cams.fy[0], cams.cx[0], cams.cy[0]]).tolist()
    np.testing.assert_allclose(got, intr, rtol=1e-6)
    if dist is None:
        assert cams.distortion is None
        return
    np.testing.assert_allclose(cams.distortion[0].numpy(), dist, rtol=1e-6)
    # the ray through pixel (col 13, row 2) must be COLMAP's unprojection of that pixel centre
    cam = pycolmap.Camera(camera_id=1, model=model, width=W, height=H, params=params)
    xy = cam.cam_from_img(np.array([[13.5, 2.5]]))[0]
    _, d = pixel_rays(cams.c2w[:1], cams.fx[:1], cams.fy[:1], cams.cx[:1], cams.cy[:1], torch.tensor([13]),
                      torch.tensor([2]), cams.distortion[:1])
    d_cam = cams.c2w[0, :, :3].T.double() @ d[0].double()  # OpenGL camera axes
    expected = np.array([xy[0], -xy[1], -1.0])
    np.testing.assert_allclose(d_cam.numpy(), expected / np.linalg.norm(expected), atol=1e-5)


def test_holdout_every_nth_sorted_image(scene):
    test = parse(scene["root"], "test", pose_source="poses_bounds")
    assert test.image_names == ["img000.png", "img008.png"]
    assert parse(scene["root"], "val").image_names == test.image_names
    assert parse(scene["root"], "test", holdout_every=3).image_names == ["img000.png", "img003.png", "img006.png",
                                                                         "img009.png"]
    assert len(parse(scene["root"], holdout_every=3).images) == 6


def test_resize_on_load_and_downscaled_folder(scene):
    import imageio.v3 as iio

    root = scene["root"]
    out = parse(root, downscale=2, pose_source="poses_bounds")
    assert out.images.hw == (6, 8)
    torch.testing.assert_close(out.cameras.fx, torch.full((8,), 7.0))
    full = iio.imread(root / "images" / "img001.png").astype(np.float32)
    box = full.reshape(6, 2, 8, 2, 3).mean(axis=(1, 3))
    np.testing.assert_array_equal(out.images.image(0), np.clip(box + 0.5, 0, 255).astype(np.uint8))
    # an images_2/ folder (PNG from JPG in real LLFF data: same stems) is read instead, with intrinsics scaled
    write_images(root / "images_2", scene["names"], size=(8, 6), seed=5)
    out2 = parse(root, downscale=2, pose_source="colmap")
    assert out2.metadata["image_folder"].endswith("images_2") and out2.metadata["resize_on_load"] == 1
    np.testing.assert_array_equal(out2.images.image(0), iio.imread(root / "images_2" / "img001.png"))
    torch.testing.assert_close(out2.cameras.fx, torch.full((8,), 7.0))


def test_world_space_box_and_bounds_when_ndc_is_off(scene):
    out = parse(scene["root"], pose_source="colmap")
    box = out.scene_box.numpy()
    t = np.asarray(out.metadata["transform"])
    truth_pts = scene["pts"] @ t[:3, :3].T + t[:3, 3]
    vis, _ = projections(scene["c2w"], scene["pts"], 14.0)
    seen = truth_pts[np.unique(np.concatenate([np.array(v, int) for v in vis]))]
    assert (seen >= box[0] - 1e-6).all() and (seen <= box[1] + 1e-6).all()
    assert out.near == pytest.approx(0.9 / 0.75)  # 0.9 x the nearest normalised depth 1/0.75
    # the far ray distance reaches the farthest depth even through the image corners
    assert out.far > float(np.max(out.metadata["bounds"]))


def test_world_far_scale_deepens_the_box_and_the_far_distance(scene):
    base = parse(scene["root"], pose_source="colmap", world_far_scale=1.0)
    deep = parse(scene["root"], pose_source="colmap", world_far_scale=1.5)
    default = parse(scene["root"], pose_source="colmap")
    assert default.far == pytest.approx(1.1 * base.far)  # the default puts the farthest surface inside the box
    assert deep.near == pytest.approx(base.near) and deep.far == pytest.approx(1.5 * base.far)
    b0, b1 = base.scene_box.numpy(), deep.scene_box.numpy()
    assert (b1[0] <= b0[0] + 1e-6).all() and (b1[1] >= b0[1] - 1e-6).all()
    # the cameras look along -z after normalisation: the far face (z min) goes deeper, the near side stays
    assert b1[0, 2] < b0[0, 2] - 0.3 * abs(b0[0, 2])
    assert b1[1, 2] == pytest.approx(b0[1, 2])
    with pytest.raises(DataError, match="world_far_scale"):
        parse(scene["root"], pose_source="colmap", world_far_scale=0.5)


# ------------------------------------------------------------------------------------------------ bad layouts
def assert_data_error(exc: pytest.ExceptionInfo, file: str, field: str) -> None:
    msg = str(exc.value)
    assert file in msg and f"[{field}" in msg, msg


def test_missing_model_files(scene):
    (scene["root"] / "sparse" / "0" / "images.bin").unlink()
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "images.bin", "images")
    for p in (scene["root"] / "sparse" / "0").iterdir():
        p.unlink()
    with pytest.raises(DataError) as exc:
        parse(scene["root"], pose_source="colmap")
    assert_data_error(exc, "cameras.bin", "cameras")


def test_missing_points_file_in_text_model(scene):
    model = scene["root"] / "sparse" / "0"
    for p in model.iterdir():
        p.unlink()
    write_colmap(model, scene["c2w"], scene["pts"], scene["names"], text=True)
    (model / "points3D.txt").unlink()
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "points3D.txt", "points3D")


def test_model_with_no_registered_images(scene):
    model = scene["root"] / "sparse" / "0"
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(camera_id=1, model="PINHOLE", width=W, height=H,
                                                    params=[14.0, 14.0, 8.0, 6.0]))
    rec.write(str(model))
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "images.bin", "images")
    assert "no registered images" in str(exc.value)


def test_unsupported_camera_model_is_named(scene):
    write_colmap(scene["root"] / "sparse" / "0", scene["c2w"], scene["pts"], scene["names"], model="OPENCV_FISHEYE",
                 params=[14.0, 14.0, 8.0, 6.0, 0.01, 0.0, 0.0, 0.0])
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "cameras.bin", "camera 1.model")
    assert "OPENCV_FISHEYE" in str(exc.value)


def test_corrupt_model_file(scene):
    (scene["root"] / "sparse" / "0" / "cameras.bin").write_bytes(b"\x01\x02\x03")
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "sparse/0/cameras.bin", "num_cameras")
    assert "file of 3 bytes is too short" in str(exc.value)


def test_model_image_missing_from_folder(scene):
    (scene["root"] / "images" / "img004.png").unlink()
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "images.bin", "images[5].name")
    assert "img004.png" in str(exc.value)


def test_poses_bounds_of_the_wrong_shape(scene):
    path = scene["root"] / "poses_bounds.npy"
    np.save(path, np.zeros((10, 15)))
    with pytest.raises(DataError) as exc:
        parse(scene["root"], pose_source="poses_bounds")
    assert_data_error(exc, "poses_bounds.npy", "shape")


def test_poses_bounds_with_fewer_rows_than_images(scene):
    path = scene["root"] / "poses_bounds.npy"
    np.save(path, np.load(path)[:9])
    with pytest.raises(DataError) as exc:
        parse(scene["root"], pose_source="poses_bounds")
    assert_data_error(exc, "poses_bounds.npy", "rows")
    assert "9 rows" in str(exc.value) and "10 images" in str(exc.value)


def test_poses_bounds_not_an_array(scene):
    (scene["root"] / "poses_bounds.npy").write_bytes(b"not numpy")
    with pytest.raises(DataError) as exc:
        parse(scene["root"], pose_source="poses_bounds")
    assert_data_error(exc, "poses_bounds.npy", "poses_bounds")


def test_paths_leaving_the_dataset_folder(scene, tmp_path):
    names = list(scene["names"])
    names[2] = "../../outside.png"
    write_images(tmp_path, ["outside.png"])
    write_colmap(scene["root"] / "sparse" / "0", scene["c2w"], scene["pts"], names)
    with pytest.raises(DataError) as exc:
        parse(scene["root"])
    assert_data_error(exc, "images.bin", "images[3].name")
    assert "leaves the dataset folder" in str(exc.value)
    with pytest.raises(DataError) as exc:
        parse(scene["root"], colmap_model="../elsewhere")
    assert "[colmap_model]" in str(exc.value) and "leaves the dataset folder" in str(exc.value)
    with pytest.raises(DataError) as exc:
        parse(scene["root"], pose_source="poses_bounds", poses_bounds_file="/etc/passwd")
    assert "[poses_bounds_file]" in str(exc.value)


def test_detection(scene, tmp_path):
    assert detect(scene["root"])
    assert not detect(tmp_path)


# ------------------------------------------------------------------------------------------------ shelf (shared)
def chordal_alignment(ours: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The rotation R minimising sum ||truth_i - R ours_i||_F (projection of sum truth_i ours_i^T onto SO(3))."""
    u, _, vt = np.linalg.svd(np.einsum("nij,nkj->ik", truth, ours))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    """Angles of rotation matrices (robust near 0: from the Frobenius distance to I)."""
    fro = np.linalg.norm(r - np.eye(3), axis=(-2, -1))
    return np.degrees(2 * np.arcsin(np.clip(fro / (2 * np.sqrt(2)), 0, 1)))


@pytest.fixture
def shelf(shared_data: Path) -> tuple[Path, np.ndarray, dict]:
    root = shared_data / "llff" / "shelf"
    gt = json.loads((root / "gt_cameras.json").read_text())
    return root, np.array([f["c2w_blender_opengl"] for f in gt["frames"]])[:, :3], gt


@pytest.mark.parametrize(("source", "centre_tol", "angle_tol"), [("colmap", 0.01, 0.2), ("poses_bounds", 1e-6, 1e-3)])
def test_shelf_cameras_match_ground_truth_up_to_similarity(shelf, source, centre_tol, angle_tol):
    root, truth, gt = shelf
    parser = LLFFDataParserConfig(data=root, pose_source=source).setup()
    train, test = parser.get_outputs("train"), parser.get_outputs("test")
    assert len(train.images) == 21 and test.image_names == ["image000.png", "image008.png", "image016.png"]
    c2w = np.zeros((24, 3, 4))
    c2w[train.metadata["split_indices"]] = train.cameras.c2w.double().numpy()
    c2w[test.metadata["split_indices"]] = test.cameras.c2w.double().numpy()
    sim = pycolmap.estimate_sim3d(c2w[:, :, 3], truth[:, :, 3])
    m = np.asarray(sim.matrix())
    err = np.linalg.norm(c2w[:, :, 3] @ m[:, :3].T + m[:, 3] - truth[:, :, 3], axis=1)
    extent = np.ptp(truth[:, :, 3], axis=0).max()
    assert err.max() < centre_tol * extent, err.max()
    r = chordal_alignment(c2w[:, :, :3], truth[:, :, :3])
    angles = rotation_angle_deg(np.einsum("nji,njk->nik", truth[:, :, :3], r @ c2w[:, :, :3]))
    assert angles.max() < angle_tol, angles.max()
    assert float(train.cameras.fx[0]) == pytest.approx(gt["fx"], rel=5e-3)
    torch.testing.assert_close(train.ndc_box, torch.tensor([[-1.5, -1.67, -1.0], [1.5, 1.67, 1.0]]))


def test_shelf_colmap_bounds_equal_imgs2poses(shelf):
    """Our COLMAP route reproduces LLFF's imgs2poses output (poses_bounds_sfm.npy) for poses and bounds."""
    root, _, _ = shelf
    out = parse(root, pose_source="colmap", holdout_every=0)
    sfm = np.load(root / "poses_bounds_sfm.npy")
    idx = out.metadata["split_indices"]
    np.testing.assert_allclose(out.metadata["raw_bounds"], sfm[:, 15:17], rtol=1e-7)
    expected = normalised_truth(out.metadata, P.parse_poses_bounds(sfm)[0])[idx]
    np.testing.assert_allclose(out.cameras.c2w.numpy(), expected, atol=2e-5)


def test_shelf_true_bounds_and_downscaled_folder(shelf):
    root, _, gt = shelf
    out = parse(root, pose_source="poses_bounds", holdout_every=0, downscale=2)
    near_far = np.array([[f["near"], f["far"]] for f in gt["frames"]])
    np.testing.assert_allclose(out.metadata["raw_bounds"], near_far, rtol=1e-9)
    assert out.images.hw == (75, 100) and out.metadata["image_folder"].endswith("images_2")
    assert float(out.cameras.fx[0]) == pytest.approx(gt["images_2"]["fx"], rel=1e-6)


def test_shelf_ndc_box_holds_the_visible_depth_range(shelf):
    """Along the corner and centre rays of every training camera, the NDC ray starts on the near plane (z = -1),
    reaches z = 1 (depth infinity) at t = 1, and the points at the image's near and far depth bounds lie inside
    TensoRF's LLFF NDC box, on the NDC ray."""
    root, _, _ = shelf
    out = parse(root)
    h, w = out.images.hw
    rows = torch.tensor([0, 0, h - 1, h - 1, h // 2])
    cols = torch.tensor([0, w - 1, 0, w - 1, w // 2])
    f = out.ndc_focal
    for i in range(len(out.images)):
        cam = out.cameras[i]
        o, d = pixel_rays(cam.c2w.expand(5, 3, 4), cam.fx.expand(5), cam.fy.expand(5), cam.cx.expand(5),
                          cam.cy.expand(5), cols, rows)
        on, dn = ndc_rays(o, d, float(w), float(h), f, near=1.0)
        torch.testing.assert_close(on[:, 2], torch.full((5,), -1.0), atol=1e-5, rtol=0)
        torch.testing.assert_close((on + dn)[:, 2], torch.ones(5), atol=1e-5, rtol=0)
        for depth in out.metadata["bounds"][i]:
            p = o + (float(depth) / (d @ -cam.c2w[0, :, 2]))[:, None] * d  # the point at that z-depth
            ndc = torch.stack([-2 * f / w * p[:, 0] / p[:, 2], -2 * f / h * p[:, 1] / p[:, 2], 1 + 2 / p[:, 2]], -1)
            assert ((ndc > out.ndc_box[0]) & (ndc < out.ndc_box[1])).all()
            t = (ndc[:, 2] - on[:, 2]) / dn[:, 2]
            torch.testing.assert_close(on + t[:, None] * dn, ndc, atol=1e-4, rtol=0)


def test_shelf_detection(shelf, shared_data):
    from darenerf_plugin.data_parsers.plenoptic import detect as detect_video

    root, _, _ = shelf
    assert detect(root) and not detect_video(root)
    assert not detect(shared_data / "plenoptic" / "kitchen")


def test_scene_info_reads_no_pixels(scene, monkeypatch):
    """scene_info (the CLI's preset decision) reads headers only."""
    import darenerf_plugin.data.images as images

    monkeypatch.setattr(images, "read_image", lambda *a, **k: (_ for _ in ()).throw(AssertionError("decoded")))
    info = LLFFDataParserConfig(data=scene["root"]).setup().scene_info()
    assert info.family == "llff" and info.forward_facing and info.image_hw == (H, W) and info.num_train_images == 8


def test_auto_downscale_reaches_the_protocol_width(tmp_path, monkeypatch):
    """downscale 0 (the default) picks the factor that brings 4032-wide originals to NeRF's 504; small images
    (like the test scenes) stay at full size."""
    import darenerf_plugin.data_parsers.llff as L

    parser = LLFFDataParserConfig(data=tmp_path).setup()
    monkeypatch.setattr(L, "_list_images", lambda folder: [folder / "IMG_0001.JPG"])
    for (w, h), factor in (((4032, 3024), 8), ((1008, 756), 2), ((504, 378), 1), ((200, 150), 1)):
        monkeypatch.setattr(L, "image_header", lambda f, field, w=w, h=h: (w, h, 3))
        assert parser._auto_factor() == factor, (w, factor)
    assert parser.resolution_note.startswith("downscale auto: 1 (200x150")
    monkeypatch.setattr(L, "image_header", lambda f, field: (4032, 3024, 3))
    parser._auto_factor()
    assert parser.resolution_note == ("downscale auto: 8 (4032x3024 -> 504x378, the LLFF protocol's ~504-pixel "
                                      "width)")


def test_images_of_another_size_than_their_camera_expects_are_scaled_with_a_warning(scene):
    """images/ holds the size the cameras were computed on (images_N/ that size / N): an image at another size is
    still used (a copy resized by hand), its intrinsics scaled to it, with a one-line warning naming it."""
    import warnings

    root = scene["root"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RunWarning)  # the matching sizes of the fixture warn of nothing
        parse(root, pose_source="colmap")
        write_images(root / "images_2", scene["names"], size=(8, 6), seed=5)
        parse(root, downscale=2, pose_source="colmap")
    write_images(root / "images", scene["names"], size=(32, 24), seed=5)  # twice the cameras' 16 x 12
    with pytest.warns(RunWarning) as caught:
        out = parse(root, pose_source="colmap", downscale=1)
    lines = [str(w.message) for w in caught if "another size" in str(w.message)]
    assert lines == [f"{root / 'images' / 'img000.png'} [images/img000.png]: 10 image(s) of another size than "
                     "their camera expects in images/ (camera 16x12, so 16x12 here); their intrinsics are scaled by "
                     "2 to the images"]
    torch.testing.assert_close(out.cameras.fx, torch.full((8,), 28.0))
