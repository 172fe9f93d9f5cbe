"""nerfstudio transforms.json parser: intrinsics (global / per frame), camera models, splits, masks, times, the
nerfstudio pose normalisation, scene boxes, detection, bad input; and a Blender scene in nerfstudio form trains
like the original."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.launch import detect_dataparser
from darenerf_plugin.data import orient
from darenerf_plugin.data_parsers.blender import BlenderDataParserConfig
from darenerf_plugin.data_parsers.nerfstudio import NerfstudioDataParserConfig
from darenerf_plugin.errors import DataError
from darenerf_plugin.kernels.rays import pixel_rays

IDENTITY = dict(orientation_method="none", center_method="none", auto_scale_poses=False)


def parse(path, split="train", **kw):
    return NerfstudioDataParserConfig(data=path, **kw).setup().get_outputs(split)


@pytest.fixture
def ns_scene(static_scene, tmp_path, nerfstudio_form):
    return nerfstudio_form(static_scene, tmp_path / "ns")


def edit(root: Path, fn) -> None:
    meta = json.loads((root / "transforms.json").read_text())
    fn(meta)
    (root / "transforms.json").write_text(json.dumps(meta))


def test_same_cameras_images_and_split_as_the_blender_form(static_scene, ns_scene):
    for split in ("train", "test"):
        b = BlenderDataParserConfig(data=static_scene).setup().get_outputs(split)
        n = parse(ns_scene, split, **IDENTITY)
        assert n.image_names == b.image_names and n.has_alpha and not n.dynamic and n.family == "nerfstudio"
        for f in ("c2w", "fx", "fy", "cx", "cy", "width", "height"):
            torch.testing.assert_close(getattr(n.cameras, f), getattr(b.cameras, f))
        np.testing.assert_array_equal(n.images.image(1), b.images.image(1))
    assert detect_dataparser(ns_scene, None)[0] == "nerfstudio"
    # instant-ngp's box for aabb_scale 1: [-0.5, 0.5] / 0.33 around the origin
    torch.testing.assert_close(n.scene_box, torch.full((2, 3), 0.5 / 0.33) * torch.tensor([[-1.0], [1.0]]))


def test_default_normalisation_is_nerfstudios(ns_scene):
    """up: the mean camera up goes to +z; poses: the mean centre to the origin; auto scale: max |t| = 1; the
    reported transform and scale map the file's cameras onto ours."""
    parser = NerfstudioDataParserConfig(data=ns_scene).setup()
    meta = json.loads((ns_scene / "transforms.json").read_text())
    raw = np.array([f["transform_matrix"] for f in sorted(meta["frames"], key=lambda f: f["file_path"])])[:, :3]
    outs = [parser.get_outputs(s) for s in ("train", "val", "test")]
    c2w = np.zeros_like(raw)
    for o in outs:
        c2w[o.metadata["split_indices"]] = o.cameras.c2w.double().numpy()
    up = c2w[:, :, 1].mean(0)
    np.testing.assert_allclose(up / np.linalg.norm(up), [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(c2w[:, :, 3].mean(0), 0, atol=1e-6)
    assert np.abs(c2w[:, :, 3]).max() == pytest.approx(1.0, abs=1e-6)
    t, s = np.array(outs[0].metadata["dataparser_transform"]), outs[0].metadata["dataparser_scale"]
    expect = orient.apply_transform(t, raw)
    expect[:, :, 3] *= s
    np.testing.assert_allclose(c2w, expect, atol=1e-5)


def test_orientation_golden_cases(look_at):
    rng = np.random.default_rng(1)
    target = np.array([0.3, -0.2, 0.5])
    eyes = target + 3 * np.stack([np.cos(a) * np.array([1, 0, 0]) + np.sin(a) * np.array([0, 1, 0.2])
                                  for a in rng.uniform(0, 2 * np.pi, 9)])
    c2w = np.stack([look_at(e, target)[:3] for e in eyes])
    np.testing.assert_allclose(orient.focus_of_attention(c2w, eyes.mean(0)), target, atol=1e-9)
    new, tr = orient.orient_and_centre(c2w, "none", "focus")
    np.testing.assert_allclose(tr[:, 3], -target, atol=1e-9)
    r = orient.rotation_between(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(r @ (np.array([1.0, 2.0, 3.0]) / math.sqrt(14)), [0, 0, 1], atol=1e-8)  # nerfstudio divides by |v|^2 + 1e-8
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-8)
    flip = orient.rotation_between(np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(flip @ [0, 0, -1.0], [0, 0, 1], atol=1e-12)
    new, _ = orient.orient_and_centre(c2w, "pca", "poses")
    spread = new[:, :, 3].var(0)
    assert spread[2] == spread.min() and new.mean(0)[2, 1] >= 0


def test_per_frame_intrinsics_distortion_and_downscaled_folder(ns_scene):
    def per_frame(meta):
        for i, f in enumerate(meta["frames"]):
            f.update(fl_x=20.0 + i, fl_y=21.0, cx=8.0, cy=8.0, w=16, h=16, k1=0.01, p2=-0.002)
        for k in ("fl_x", "fl_y", "cx", "cy", "w", "h"):
            del meta[k]
    edit(ns_scene, per_frame)
    out = parse(ns_scene, **IDENTITY)
    np.testing.assert_allclose(out.cameras.fx.numpy(), [20, 21, 22, 23, 24, 25], atol=1e-6)
    torch.testing.assert_close(out.cameras.distortion[0], torch.tensor([0.01, 0.0, 0.0, -0.002]))
    assert out.cameras.fisheye is None
    half = parse(ns_scene, downscale=2, **IDENTITY)
    assert half.images.hw == (8, 8) and float(half.cameras.fx[0]) == pytest.approx(10.0)


def test_fisheye_rays_leave_at_the_undistorted_angle(ns_scene):
    edit(ns_scene, lambda m: m.update(camera_model="OPENCV_FISHEYE", k1=0.1, k2=0.0, k3=0.0, k4=0.0))
    out = parse(ns_scene, **IDENTITY)
    cam = out.cameras[0]
    assert bool(cam.fisheye.all())
    # theta = 0.5 rad images at radius theta (1 + k1 theta^2) = 0.5125 focal lengths from the centre
    col = float(cam.cx[0] + 0.5125 * cam.fx[0]) - 0.5
    o, d = pixel_rays(cam.c2w, cam.fx, cam.fy, cam.cx, cam.cy, torch.tensor([col]), torch.tensor([7.5]),
                      cam.distortion, cam.fisheye)
    forward = -cam.c2w[0, :, 2]
    assert math.acos(float(d[0] @ forward)) == pytest.approx(0.5, abs=1e-5)


def test_fraction_split_rule_and_split_lists(ns_scene):
    edit(ns_scene, lambda m: [m.pop(k) for k in ("train_filenames", "val_filenames", "test_filenames")])
    parser = NerfstudioDataParserConfig(data=ns_scene).setup()
    n = 10  # 6 train + 2 val + 2 test frames
    train = np.linspace(0, n - 1, math.ceil(n * 0.9), dtype=int)
    np.testing.assert_array_equal(parser.get_outputs("train").metadata["split_indices"], train)
    np.testing.assert_array_equal(parser.get_outputs("test").metadata["split_indices"], np.setdiff1d(range(n), train))
    edit(ns_scene, lambda m: m.update(train_filenames=["train/r_0.png", "train/r_1.png"],
                                      val_filenames=["val/r_0.png"]))
    assert parse(ns_scene, "test").image_names == ["r_0.png"]  # no test list: the val list evaluates
    edit(ns_scene, lambda m: m.update(val_filenames=["val/nope.png"]))
    with pytest.raises(DataError, match=r"val_filenames\[0\].*not the file_path of any frame"):
        parse(ns_scene, "test")


def test_masks_keep_their_pixels_out_of_training(ns_scene, tmp_path):
    import imageio.v3 as iio

    from darenerf_plugin.data.datamanager import DataManagerConfig

    (ns_scene / "masks").mkdir()
    mask = np.zeros((16, 16), np.uint8)
    mask[:, :8] = 255

    def add_masks(meta):
        for i, f in enumerate(meta["frames"]):
            iio.imwrite(ns_scene / "masks" / f"m{i}.png", mask)
            f["mask_path"] = f"masks/m{i}.png"
    edit(ns_scene, add_masks)
    train = parse(ns_scene, **IDENTITY)
    dm = DataManagerConfig(filter_rays_outside_box=False).setup(train=train, test=None, max_steps=1,
                                                               device=torch.device("cpu"))
    flat = dm.sampler.sample(4096, 0, torch.Generator().manual_seed(0))
    assert int((flat % 16).max()) < 8  # only the left half of every image is drawn
    edit(ns_scene, lambda m: m["frames"][3].pop("mask_path"))
    with pytest.raises(DataError, match="mask_path.*missing while other frames"):
        parse(ns_scene)


def test_times_make_a_dynamic_scene(dynamic_scene, tmp_path, nerfstudio_form):
    out = parse(nerfstudio_form(dynamic_scene, tmp_path / "dyn"))
    assert out.dynamic and out.num_times == 6 and float(out.cameras.times.max()) == 1.0


def test_scene_box_rules(ns_scene):
    edit(ns_scene, lambda m: m.pop("aabb_scale"))
    out = parse(ns_scene)
    torch.testing.assert_close(out.scene_box, torch.tensor([[-1.0] * 3, [1.0] * 3]))
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3))
    lines = ["ply", "format ascii 1.0", "element vertex 200", "property float x", "property float y",
             "property float z", "end_header"] + [" ".join(map(str, p)) for p in pts]
    (ns_scene / "sparse_pc.ply").write_text("\n".join(lines) + "\n")
    edit(ns_scene, lambda m: m.update(ply_file_path="sparse_pc.ply"))
    box = parse(ns_scene, **IDENTITY, box_padding=0.0).scene_box
    torch.testing.assert_close(box, torch.from_numpy(np.percentile(pts, [1, 99], axis=0)).float())


@pytest.mark.parametrize(("change", "needle"), [
    (lambda m: m.pop("fl_x"), r"\[frames\[0\]\.fl_x\]: missing"),
    (lambda m: m.update(camera_model="EQUIRECTANGULAR"), r"\[camera_model\]: unsupported camera model"),
    (lambda m: m.update(k3=0.1), r"\.k3\]: k3 is not supported"),
    (lambda m: m["frames"][2].update(transform_matrix=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),
     r"transform_matrix\]: not a rigid motion"),
    (lambda m: m["frames"][1].update(file_path="../outside.png"), r"leaves the dataset folder"),
    (lambda m: m["frames"][1].update(file_path="train/missing.png"), r"image file is missing"),
    (lambda m: m["frames"][0].update(time=0.5), r"time\]: missing while other frames have a time"),
    (lambda m: m.update(frames=[]), r"\[frames\]: missing or empty"),
])
def test_bad_input_names_the_file_and_field(ns_scene, change, needle):
    edit(ns_scene, change)
    with pytest.raises(DataError, match=needle) as err:
        parse(ns_scene)
    assert "transforms.json" in str(err.value) or "missing.png" in str(err.value)


def test_not_json(ns_scene):
    (ns_scene / "transforms.json").write_text("{")
    assert detect_dataparser(ns_scene, None)[0] == "nerfstudio"
    with pytest.raises(DataError, match="not valid JSON"):
        parse(ns_scene)


@pytest.mark.parametrize("scene", ["generated", "shared toys"])
def test_trains_to_the_psnr_of_the_blender_form(scene, request, tmp_path, nerfstudio_form):
    """Equal steps, equal world: the two forms reach the same test PSNR (within 0.2 dB), on a generated scene and
    on the shared NeRF-synthetic toys (rendered by Blender, RGBA)."""
    from darenerf_plugin.launch import build_config
    from darenerf_plugin.engine.trainer import Trainer

    if scene == "generated":
        static_scene = request.getfixturevalue("static_scene")
    else:
        static_scene = request.getfixturevalue("shared_data") / "blender_static" / "toys"
    ns_scene = nerfstudio_form(static_scene, tmp_path / "ns")

    flags = ["--max-steps", "40", "--datamanager.batch-size", "256", "--model.grid.init-voxels", str(24**3),
             "--model.grid.final-voxels", str(32**3), "--model.grid.upsample-steps", "20",
             "--model.occupancy.update-steps", "20", "--eval-every", "0", "--threads", "1"]
    ident = ["--dataparser.orientation-method", "none", "--dataparser.center-method", "none",
             "--dataparser.no-auto-scale-poses"]
    psnr = {}
    for name, data, extra in (("blender", static_scene, []), ("nerfstudio", ns_scene, ident)):
        cfg = build_config("tensorf", ["--data", str(data), *flags, *extra])
        cfg.output_dir = tmp_path / name
        trainer = Trainer(cfg, quiet=True)
        trainer.train()
        psnr[name] = trainer.evaluate_psnr(4)  # the same 4 evenly spaced test views for both forms
    assert psnr["blender"] > 12 and abs(psnr["blender"] - psnr["nerfstudio"]) < 0.2, psnr
