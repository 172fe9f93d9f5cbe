"""Dataset files and paths, image modes and degenerate geometry: exit 2 and one line naming the file and the field,
for every format (the checks live in the shared path, image and dataparser-output layers), nothing written."""

import json
import math
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.data.image_files import read_image
from darenerf_plugin.errors import DataError

from .conftest import MICRO, assert_one_line_error, llff_scene, tree


def _edit(scene: Path, split: str, fn) -> None:
    path = scene / f"transforms_{split}.json"
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta))


def _set_frame(i, key, value, split="train"):
    return lambda s: _edit(s, split, lambda m: m["frames"][i].__setitem__(key, value))


def _png_claiming(path: Path, w: int, h: int) -> None:
    """A PNG whose header claims w x h pixels, with almost no data (a decompression bomb's first bytes)."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + chunk(b"IEND", b""))


def _symlink_loop(s: Path) -> None:
    os.symlink("loop.png", s / "train" / "loop.png")
    _set_frame(0, "file_path", "./train/loop")(s)


def _pose_overflow(s: Path) -> None:
    def edit(m):
        m["frames"][1]["transform_matrix"][0][3] = 1e39  # finite in float64, infinite in float32
    _edit(s, "train", edit)


def _exif_rotated(s: Path) -> None:
    im = Image.open(s / "train" / "r_2.png")
    exif = Image.Exif()
    exif[0x0112] = 6
    im.save(s / "train" / "r_2.png", exif=exif)


def _cmyk(s: Path) -> None:
    Image.new("CMYK", (16, 16)).save(s / "train" / "r_3.jpg")
    _set_frame(3, "file_path", "./train/r_3.jpg")(s)


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:80])


CASES = [
    ("nul_in_file_path", _set_frame(0, "file_path", "./train/r_0\x00.png"),
     "transforms_train.json [frames[0].file_path]: path './train/r_0\\x00.png' holds NUL or control characters"),
    ("over_long_name", _set_frame(1, "file_path", "./train/" + "a" * 300),
     "[frames[1].file_path]: path of 312 characters has a name longer than the file system allows"),
    ("symlink_loop", _symlink_loop, "[frames[0].file_path]: path './train/loop.png' cannot be resolved (a symlink loop)"),
    ("json_nested_too_deep", lambda s: (s / "transforms_train.json").write_text("[" * 100000 + "]" * 100000),
     "transforms_train.json: not valid JSON here: nested too deeply"),
    ("decompression_bomb", lambda s: _png_claiming(s / "train" / "r_1.png", 60000, 60000),
     "r_1.png [transforms_train.json frames[1]]: refused before decoding"),
    ("header_over_limit", lambda s: _png_claiming(s / "train" / "r_1.png", 12000, 12000),
     "r_1.png [transforms_train.json frames[1]]: image header claims 12000x12000 pixels (over 134217728)"),
    ("exif_rotated", _exif_rotated, "r_2.png [transforms_train.json frames[2]]: EXIF orientation 6"),
    ("cmyk", _cmyk, "r_3.jpg [transforms_train.json frames[3]]: unsupported image mode CMYK"),
    ("infinite_focal_length", lambda s: _edit(s, "train", lambda m: m.__setitem__("camera_angle_x", 1e-320)),
     "transforms_train.json [camera_angle_x]: gives a focal length that is not a positive finite number"),
    ("pose_overflows_float32", _pose_overflow,
     "transforms_train.json [frames[1].transform_matrix]: is not finite in float32"),
    ("test_split_without_times", lambda s: _edit(s, "test", lambda m: [f.pop("time") for f in m["frames"]]),
     "transforms_test.json [frames[0].time]: the test split has no times but the train split has"),
    ("truncated_test_image", lambda s: _truncate(s / "test" / "r_1.png"), "r_1.png [transforms_test.json frames[1]]"),
    ("missing_transform_matrix", lambda s: _edit(s, "train", lambda m: m["frames"][2].pop("transform_matrix")),
     "transforms_train.json [frames[2].transform_matrix]: missing (every frame needs its 4x4 camera-to-world)"),
]


@pytest.mark.parametrize("name,breaker,needle", CASES, ids=[c[0] for c in CASES])
def test_blender_dataset_faults(name, breaker, needle, dynamic_scene, tmp_path, cli):
    breaker(dynamic_scene)
    out = tmp_path / "out"
    before = tree(dynamic_scene)
    code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", dynamic_scene, "--output-dir", out, *MICRO,
                                                 "--max-steps", "1"])
    assert_one_line_error(code, err, "darenerf-train", needle)
    assert not out.exists() and tree(dynamic_scene) == before


# ------------------------------------------------------------------------------ image modes (decoder golden cases)
def _save(tmp_path, im, name="x.png", **kw):
    im.save(tmp_path / name, **kw)
    return tmp_path / name


def test_palette_with_transparency_keeps_its_alpha(tmp_path):
    im = Image.new("P", (4, 4))
    im.putpalette([0, 0, 0, 255, 0, 0, 0, 255, 0] + [0] * (256 * 3 - 9))
    im.putdata([0, 1, 2, 1] * 4)  # index 0 is transparent
    out = read_image(_save(tmp_path, im, transparency=0), "f")
    assert out.shape == (4, 4, 4)
    assert out[0, 0].tolist() == [0, 0, 0, 0] and out[0, 1].tolist() == [255, 0, 0, 255]
    assert out[0, 2].tolist() == [0, 255, 0, 255]


@pytest.mark.parametrize("mode,value,expected", [
    ("L", 77, [77, 77, 77]), ("LA", (77, 128), [77, 77, 77, 128]), ("RGB", (1, 2, 3), [1, 2, 3]),
    ("RGBA", (1, 2, 3, 4), [1, 2, 3, 4]), ("1", 1, [255, 255, 255]), ("P", 5, [5, 5, 5]),
])
def test_modes_decode_as_they_are(mode, value, expected, tmp_path):
    im = Image.new(mode, (3, 2), value)
    if mode == "P":
        im.putpalette([v for i in range(256) for v in (i, i, i)])
    assert read_image(_save(tmp_path, im), "f")[1, 2].tolist() == expected


def test_sixteen_bit_grey_rounds_to_eight_bits(tmp_path):
    grey = np.array([[0, 257 * 100, 257 * 100 + 128, 65535]], np.uint16)
    path = tmp_path / "g16.png"
    Image.fromarray(grey).save(path)
    assert read_image(path, "f")[0, :, 0].tolist() == [0, 100, 100, 255]


def test_float_images_are_refused(tmp_path):
    path = _save(tmp_path, Image.new("F", (2, 2), 0.5), "f.tif")
    with pytest.raises(DataError, match=r"f.tif \[field\]: unsupported image mode F"):
        read_image(path, "field")


# ------------------------------------------------------------------------------ other formats share the layers
def test_llff_image_link_leaving_the_dataset(tmp_path, cli):
    scene = llff_scene(tmp_path / "llff")
    outside = tmp_path / "secret.png"
    Image.new("RGB", (16, 12)).save(outside)
    (scene / "images" / "im1.png").unlink()
    os.symlink(outside, scene / "images" / "im1.png")
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{scene / 'images'} [images im1.png]: path 'images/im1.png' "
                                                       f"leaves the dataset folder")


def test_llff_near_bound_that_makes_the_box_infinite(tmp_path, cli):
    scene = llff_scene(tmp_path / "llff")
    pb = np.load(scene / "poses_bounds.npy")
    pb[:, 15] = 1e-300  # a near bound so small that bd_factor scaling overflows
    np.save(scene / "poses_bounds.npy", pb)
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", tmp_path / "o", *MICRO,
                                                 "--datamanager.ndc", "off"])
    line = assert_one_line_error(code, err, "darenerf-train", "poses_bounds.npy [")
    assert "pose" in line or "near/far" in line


def test_plenoptic_video_link_leaving_the_dataset(tmp_path, cli):
    scene = tmp_path / "video"
    scene.mkdir()
    (tmp_path / "elsewhere.mp4").write_bytes(b"x")
    os.symlink(tmp_path / "elsewhere.mp4", scene / "cam00.mp4")
    np.save(scene / "poses_bounds.npy", np.zeros((1, 17)))
    code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", scene, "--output-dir", tmp_path / "o"])
    assert_one_line_error(code, err, "darenerf-train", "[videos cam00.mp4]: path 'cam00.mp4' leaves the dataset")


def test_llff_poses_bounds_written_as_text(tmp_path, cli):
    scene = llff_scene(tmp_path / "llff")
    np.savetxt(scene / "poses_bounds.npy", np.load(scene / "poses_bounds.npy"))
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", "poses_bounds.npy [poses_bounds]: not a NumPy .npy array file "
                                                       "(no .npy header: text, or pickled data, which is never loaded)")


def test_plenoptic_pose_rows_are_counted_in_camera_videos(tmp_path, cli):
    scene = tmp_path / "video"
    scene.mkdir()
    for i in range(2):
        (scene / f"cam{i:02d}.mp4").write_bytes(b"x")
    np.save(scene / "poses_bounds.npy", np.zeros((1, 17)))
    code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", scene, "--output-dir", tmp_path / "o"])
    assert_one_line_error(code, err, "darenerf-train", "poses_bounds.npy [rows]: has 1 rows but the folder has 2 "
                                                       "camera videos")
