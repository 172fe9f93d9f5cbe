"""nerfstudio input that is malformed: a damaged sparse point cloud (ply_file_path) is one line naming the .ply file
and the header line, element or vertex at fault; geometry errors name transforms.json and the field as the file
has it (frames[i] is the file's index, not the position after nerfstudio's sorting by image path)."""

import json
import struct

import numpy as np
import pytest

from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.data.ply import read_ply_points
from darenerf_plugin.data_parsers.nerfstudio import NerfstudioDataParserConfig
from darenerf_plugin.errors import DataError

from .conftest import MICRO, assert_one_line_error, tree

HEADER = ["ply", "format ascii 1.0", "element vertex {n}", "property float x", "property float y",
          "property float z", "end_header"]


def ascii_ply(count: str | int, rows: list[str], newline_after_header: bool = True) -> bytes:
    head = "\n".join(HEADER).format(n=count)
    return (head + ("\n" if newline_after_header else "") + "".join(r + "\n" for r in rows)).encode()


def binary_ply(count: int, points: np.ndarray, cut: int = 0) -> bytes:
    head = "\n".join(HEADER).replace("ascii", "binary_little_endian").format(n=count) + "\n"
    body = b"".join(struct.pack("<fff", *p) for p in points)
    return head.encode() + body[: len(body) - cut]


POINTS = np.random.default_rng(0).uniform(-0.5, 0.5, (20, 3))

BAD_PLY = [
    (ascii_ply("many", ["0 0 0"]), "[header line 3]: element vertex count 'many' is not a non-negative integer"),
    (ascii_ply(10, ["0 0 0"] * 9 + ["1 abc 2"]), "[line 17, vertex 9]: y = 'abc' is not a number"),
    (binary_ply(1000, POINTS, cut=5), "[element vertex]: 1000 vertices of 12 bytes need 12000 bytes but the file "
                                      "holds 235 after its header"),
    (ascii_ply(0, [], newline_after_header=False), "[header]: the file ends at end_header"),
    (ascii_ply(30, ["0 0 0"] * 20), "[element vertex]: 30 vertices declared but the file holds 20 lines"),
    (ascii_ply(3, ["0 0 0", "1 2", "3 4 5"]), "[line 9, vertex 1]: 2 values for the 3 vertex properties"),
    (ascii_ply(3, ["0 0 0"] * 3).replace(b"property float z", b"property float w"),
     "[element vertex]: no z property"),
    (ascii_ply(3, ["0 0 0"] * 3).replace(b"ascii", b"utf8"), "[header line 2]: unsupported format"),
    (ascii_ply(3, ["0 0 0"] * 3).replace(b"property float y", b"property list uchar int y"),
     "[element vertex]: property y is a list"),
]


@pytest.mark.parametrize(("data", "needle"), BAD_PLY)
def test_a_malformed_ply_names_the_file_and_what_is_wrong(tmp_path, data, needle):
    ply = tmp_path / "sparse_pc.ply"
    ply.write_bytes(data)
    with pytest.raises(DataError) as err:
        read_ply_points(ply, "ply_file_path")
    assert str(err.value).startswith(f"{ply} "), err.value
    assert needle in str(err.value)


def test_well_formed_plies_read_exactly(tmp_path):
    ply = tmp_path / "p.ply"
    ply.write_bytes(binary_ply(20, POINTS))
    np.testing.assert_array_equal(read_ply_points(ply, "f"), POINTS.astype(np.float32).astype(np.float64))
    # big-endian doubles with CRLF line ends and a colour property, as other writers produce
    head = "\r\n".join(["ply", "format binary_big_endian 1.0", "comment from a scanner", "element vertex 2",
                        "property double x", "property double y", "property double z", "property uchar red",
                        "element face 0", "property list uchar int vertex_indices", "end_header"]) + "\r\n"
    ply.write_bytes(head.encode() + struct.pack(">dddB", 1, 2, 3, 9) + struct.pack(">dddB", -4, 5.5, 6, 9))
    np.testing.assert_array_equal(read_ply_points(ply, "f"), [[1, 2, 3], [-4, 5.5, 6]])
    ply.write_bytes(ascii_ply(3, ["1 2 3", "nan 0 0", "4 5 6"]))
    np.testing.assert_array_equal(read_ply_points(ply, "f"), [[1, 2, 3], [4, 5, 6]])  # non-finite points dropped
    # darenerf-process's own layout: ASCII x y z and uint8 colours
    head = ["ply", "format ascii 1.0", "element vertex 2", "property float x", "property float y",
            "property float z", "property uint8 red", "property uint8 green", "property uint8 blue", "end_header"]
    ply.write_text("\n".join(head + ["0.500000 -1.250000 2.000000 255 0 7", "3.000000 4.000000 5.000000 1 2 3"])
                   + "\n")
    np.testing.assert_array_equal(read_ply_points(ply, "f"), [[0.5, -1.25, 2], [3, 4, 5]])


def _edit(root, fn):
    meta = json.loads((root / "transforms.json").read_text())
    fn(meta)
    (root / "transforms.json").write_text(json.dumps(meta))


@pytest.fixture
def ns_scene(static_scene, tmp_path, nerfstudio_form):
    return nerfstudio_form(static_scene, tmp_path / "ns", aabb_scale=None)


def test_train_on_a_truncated_point_cloud_is_one_line_and_writes_nothing(ns_scene, tmp_path, cli):
    (ns_scene / "sparse_pc.ply").write_bytes(binary_ply(1000, POINTS, cut=5))
    _edit(ns_scene, lambda m: m.update(ply_file_path="sparse_pc.ply"))
    out = tmp_path / "run"
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", ns_scene, "--output-dir", out, *MICRO,
                                                 "--max-steps", "1"])
    assert_one_line_error(code, err, "darenerf-train", f"{ns_scene / 'sparse_pc.ply'} [element vertex]: 1000 "
                                                       "vertices of 12 bytes need 12000 bytes")
    assert tree(out) == []


def test_an_empty_test_list_is_named(ns_scene):
    _edit(ns_scene, lambda m: m.update(test_filenames=[], val_filenames=[]))
    with pytest.raises(DataError) as err:
        NerfstudioDataParserConfig(data=ns_scene).setup().get_outputs("test")
    assert str(err.value) == f"{ns_scene / 'transforms.json'} [test_filenames]: is empty: the test split has no images"


@pytest.fixture
def ns_twelve(tmp_path, nerfstudio_form):
    """12 training frames: sorted by image path (r_0, r_1, r_10, r_11, r_2, ...) frame 3 is the 6th camera."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_fixtures", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return nerfstudio_form(mod.write_blender_scene(tmp_path / "twelve", n_train=12), tmp_path / "ns12")


@pytest.mark.parametrize(("change", "field"), [
    (lambda m: m["frames"][3]["transform_matrix"][0].__setitem__(3, 1e39), "frames[3].transform_matrix"),
    (lambda m: m.update(fl_x=1e39), "fl_x/fl_y"),
])
def test_geometry_errors_name_transforms_json_and_the_frame_of_the_file(ns_twelve, change, field):
    _edit(ns_twelve, change)
    config = NerfstudioDataParserConfig(data=ns_twelve, orientation_method="none", center_method="none",
                                        auto_scale_poses=False)
    with pytest.raises(DataError) as err:
        config.setup().get_outputs("train")
    assert str(err.value).startswith(f"{ns_twelve / 'transforms.json'} [{field}]: "), err.value


def test_one_far_camera_under_auto_scale_is_a_warning_naming_its_frame(static_scene, tmp_path, nerfstudio_form):
    """nerfstudio's auto scale fits the farthest camera into [-1, 1]^3: a pose 100x too far crowds the others into
    the centre. The scene still loads (as in nerfstudio), with one line naming the frame."""
    import warnings

    from darenerf_plugin.errors import RunWarning

    ns = nerfstudio_form(static_scene, tmp_path / "ns")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RunWarning)  # the ring of cameras as written: no warning
        NerfstudioDataParserConfig(data=ns).setup().get_outputs("train")
    meta = json.loads((ns / "transforms.json").read_text())
    m = np.array(meta["frames"][2]["transform_matrix"], dtype=float)
    m[:3, 3] *= 100.0
    meta["frames"][2]["transform_matrix"] = m.tolist()
    (ns / "transforms.json").write_text(json.dumps(meta))
    with pytest.warns(RunWarning) as caught:
        NerfstudioDataParserConfig(data=ns).setup().get_outputs("train")
    lines = [str(w.message) for w in caught if "farther from the cameras" in str(w.message)]
    assert len(lines) == 1 and lines[0].startswith(f"{ns / 'transforms.json'} [frames[2].transform_matrix]: this "
                                                   "camera is "), lines


def test_a_lens_model_that_cannot_be_inverted_is_named_and_writes_nothing(ns_scene, tmp_path, cli):
    """k1 = -10 on a 40-degree camera: r (1 - 10 r^2) peaks at a distorted radius of 0.12, so the border pixels
    (normalised radii 0.35 to 0.49) have no undistorted point and their rays would point anywhere. One line naming
    transforms.json, the coefficient and how far off the round trip is."""
    _edit(ns_scene, lambda m: m.update(camera_model="OPENCV", k1=-10.0))
    out = tmp_path / "run"
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", ns_scene, "--output-dir", out, *MICRO,
                                                 "--max-steps", "1"])
    assert_one_line_error(code, err, "darenerf-train", f"{ns_scene / 'transforms.json'} [k1]: the lens distortion "
                          "(k1=-10, k2=0, p1=0, p2=0) cannot be inverted over the image", "px off its pixel")
    assert tree(out) == []


@pytest.mark.parametrize(("model", "coefficients", "ok"), [
    ("OPENCV", {"k1": -0.35, "k2": 0.12}, True),  # strong barrel: the fixed-point iteration alone is 400 px off
    ("OPENCV", {"k1": -1.5}, False),  # 1 - 1.5 r^2 reaches 0 inside the image
    ("OPENCV_FISHEYE", {"k1": 0.05, "k2": -0.01, "k3": 0.002}, True),
    ("OPENCV_FISHEYE", {"k1": -0.5}, False),  # theta (1 - 0.5 theta^2) peaks at 0.54: no inverse beyond
])
def test_lens_models_are_accepted_exactly_when_invertible(ns_scene, model, coefficients, ok):
    """A wide image (normalised corner radius 1.38, 1920 x 1080 pixels at fx = 800): real wide-angle calibrations
    load, models without an inverse inside the image are refused by name."""
    def change(m):
        m.update(camera_model=model, w=1920, h=1080, fl_x=800.0, fl_y=800.0, cx=960.0, cy=540.0, **coefficients)
    _edit(ns_scene, change)
    for f in ns_scene.rglob("*.png"):  # images of the size the cameras say
        import imageio.v3 as iio

        iio.imwrite(f, np.zeros((1080, 1920, 4), np.uint8))
    parser = NerfstudioDataParserConfig(data=ns_scene).setup()
    if ok:
        assert parser.get_outputs("train").cameras.distortion is not None
    else:
        with pytest.raises(DataError, match=r"cannot be inverted over the image"):
            parser.get_outputs("train")
