"""Random edits of the pose files a user hand-edits (a Blender / D-NeRF transforms JSON, nerfstudio's
transforms.json, LLFF's poses_bounds.npy): each edited dataset is either trained (exit 0, no numpy overflow on the
way) or refused with one line naming the file, and the golden cases those edits found: a rotation entry of 1e308,
a pose 1e30 away under nerfstudio's auto scale, a frames list that is not one, a per-frame intrinsic the top level
overrides, a near bound of 1e-300, an image size below one pixel, complex numbers."""

from __future__ import annotations

import json
import random
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.data.validate import check_rigid
from darenerf_plugin.errors import DataError, RunWarning

from .conftest import MICRO, assert_one_line_error, llff_scene

VALUES = [None, "", "abc", [], {}, 0, -1, 1e308, float("nan"), float("inf"), True, [1, 2], [[1, 2], [3, 4]], 0.5, 2,
          -0.5, 1.5, [[0.0] * 4] * 4, "../../etc/passwd", 10**30]


def _run(cli, argv: list[str]) -> tuple[int, str, list[str]]:
    """darenerf-train through the ``cli`` fixture: (exit status, stderr, RuntimeWarnings raised on the way)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, _, err = cli(train, "darenerf-train", argv)
    return code, err, [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]


def _nodes(x, path=()):
    yield path, x
    children = x.items() if isinstance(x, dict) else enumerate(x) if isinstance(x, list) else ()
    for k, v in children:
        yield from _nodes(v, path + (k,))


def _edit_json(meta: dict, rng: random.Random) -> str:
    path, value = rng.choice(list(_nodes(meta))[1:])
    parent = meta
    for key in path[:-1]:
        parent = parent[key]
    kind = rng.choice(["replace", "replace", "replace", "delete", "duplicate"])
    if kind == "delete":
        del parent[path[-1]]
    elif kind == "duplicate" and isinstance(parent, list):
        parent.insert(path[-1], json.loads(json.dumps(parent[path[-1]])))
    else:
        kind, parent[path[-1]] = "replace", rng.choice(VALUES)
    return f"{kind} {path}"


def _assert_clean(code: int, err: str, overflow: list[str], needle: str, what: str) -> None:
    assert not overflow, (what, overflow)
    if code == 0:
        return
    lines = [x for x in err.splitlines() if x.strip() and not x.startswith("warning: ")]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("darenerf-train: error: "), (what, err[-800:])
    assert needle in lines[0], (what, lines[0])


@pytest.mark.parametrize("form", ["blender", "nerfstudio"])
def test_every_json_edit_trains_or_is_named(form, dynamic_scene, tmp_path, nerfstudio_form, cli):
    """60 random edits of one node each (replaced by a value of another type or range, deleted, duplicated)."""
    base = dynamic_scene if form == "blender" else nerfstudio_form(dynamic_scene, tmp_path / "ns")
    rng = random.Random(1)
    for trial in range(60):
        work = tmp_path / f"e{trial}"
        shutil.copytree(base, work)
        split = rng.choice(["train", "test"]) if form == "blender" else None
        name = f"transforms_{split}.json" if split else "transforms.json"
        meta = json.loads((work / name).read_text())
        what = f"{name}: {_edit_json(meta, rng)}"
        (work / name).write_text(json.dumps(meta))
        code, err, overflow = _run(cli, ["hexplane", "--data", work, "--output-dir", work / "out", *MICRO,
                                         "--max-steps", "1"])
        _assert_clean(code, err, overflow, ".json", what)
        shutil.rmtree(work)


def test_every_poses_bounds_edit_trains_or_is_named(tmp_path, cli):
    """60 random edits of poses_bounds.npy: one element set to an extreme value, a row or column removed, another
    dtype, near and far swapped, a pose scaled; NDC on and off."""
    base = llff_scene(tmp_path / "base", n=4)
    values = [0.0, -1.0, 1e308, 1e-300, np.nan, np.inf, 1e30, 0.5, 1e6, 1e-8]
    rng = random.Random(0)
    for trial in range(60):
        a = np.load(base / "poses_bounds.npy")
        kind = rng.choice(["element", "element", "element", "row", "column", "dtype", "swap", "scale"])
        i = rng.randrange(len(a))
        if kind == "element":
            a[i, rng.randrange(17)] = rng.choice(values)
        elif kind == "row":
            a = np.delete(a, i, 0)
        elif kind == "column":
            a = np.delete(a, rng.randrange(17), 1)
        elif kind == "dtype":
            a = a.astype(rng.choice([np.float16, np.int64, np.complex64, np.bool_, "U8"]))
        elif kind == "swap":
            a[i, 15], a[i, 16] = a[i, 16], a[i, 15]
        else:
            a[i, :15] *= rng.choice([2.0, 1e10, -1.0])
        work = tmp_path / f"e{trial}"
        shutil.copytree(base, work)
        np.save(work / "poses_bounds.npy", a)
        ndc = "on" if trial % 2 else "off"
        code, err, overflow = _run(cli, ["tensorf", "--data", work, "--output-dir", work / "out", *MICRO,
                                         "--max-steps", "1", "--datamanager.ndc", ndc])
        _assert_clean(code, err, overflow, "poses_bounds.npy", f"{kind} row {i}, ndc {ndc}")
        shutil.rmtree(work)


# ------------------------------------------------------------------------------------- golden cases of the edits
def test_rotation_entry_too_large_to_square_is_named_without_overflow(tmp_path):
    m = np.eye(4)
    m[1, 1] = 1e308
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(DataError, match=r"x \[pose\]: not a rigid motion: rotation part is not orthonormal "
                                            r"\(an entry of magnitude 1e\+308; a rotation's are at most 1\)"):
            check_rigid(m, Path("x"), "pose")


def _ns_scene(dynamic_scene: Path, tmp_path: Path, nerfstudio_form, edit) -> Path:
    ns = nerfstudio_form(dynamic_scene, tmp_path / "ns")
    meta = json.loads((ns / "transforms.json").read_text())
    edit(meta)
    (ns / "transforms.json").write_text(json.dumps(meta))
    return ns


@pytest.mark.parametrize("far", [1e30, 1e308])
def test_pose_so_far_that_the_auto_scale_leaves_no_box_names_its_frame(far, dynamic_scene, tmp_path,
                                                                      nerfstudio_form, cli):
    """nerfstudio's auto scale fits the farthest camera into [-1, 1]^3: a camera 1e30 away shrinks the scene box
    below float32's resolution. The frame is named, not the aabb_scale the box came from."""
    ns = _ns_scene(dynamic_scene, tmp_path, nerfstudio_form,
                   lambda m: m["frames"][3]["transform_matrix"][0].__setitem__(3, far))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", ns, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{ns / 'transforms.json'} [frames[3].transform_matrix]: "
                          "this camera is ", "farther from the cameras' median position than the median camera; the "
                          "auto scale fits the cameras to it, which shrinks the scene box to nothing")


@pytest.mark.parametrize("frames", [None, 3, {"file_path": "x"}])
def test_transforms_json_whose_frames_are_missing_or_not_a_list_is_named(frames, dynamic_scene, tmp_path,
                                                                         nerfstudio_form, cli):
    """The file is still recognised as nerfstudio's (it has its intrinsics), so the error names its frames
    rather than saying that no dataparser recognises the folder."""
    def edit(m):
        if frames is None:
            del m["frames"]
        else:
            m["frames"] = frames
    ns = _ns_scene(dynamic_scene, tmp_path, nerfstudio_form, edit)
    code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", ns, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{ns / 'transforms.json'} [frames]: missing or empty "
                                                       "(expected a list of frames)")


def test_per_frame_intrinsic_the_top_level_overrides_is_said_once(dynamic_scene, tmp_path, nerfstudio_form, cli):
    """nerfstudio reads the top-level fl_x / cx / ... whenever the file has one; a frame's own differing value is
    unused, which the run says once (not once per parse of the file), naming the frame."""
    def edit(m):
        m["frames"][1]["cx"] = "abc"
        m["frames"][2]["fl_x"] = m["fl_x"] * 2
    ns = _ns_scene(dynamic_scene, tmp_path, nerfstudio_form, edit)
    with pytest.warns(RunWarning) as caught:
        code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", ns, "--output-dir", tmp_path / "o", *MICRO,
                                                     "--max-steps", "1"])
    assert code == 0, err
    said = [str(w.message) for w in caught if "differs from the top-level" in str(w.message)]
    assert said == [f"{ns / 'transforms.json'} [frames[1].cx]: 'abc' differs from the top-level cx 8.0, which is "
                    "used, as nerfstudio does (and 1 more frame values)"], said


def test_box_that_no_training_ray_meets_names_the_box_source(dynamic_scene, tmp_path, nerfstudio_form, cli):
    """A camera 100x too far under the auto scale crowds the others into a corner, away from the box: the
    refusal names the file and the field the box came from (and the warning before it the frame)."""
    def edit(m):
        pose = np.array(m["frames"][2]["transform_matrix"])
        pose[:3, 3] *= 100.0
        m["frames"][2]["transform_matrix"] = pose.tolist()
    ns = _ns_scene(dynamic_scene, tmp_path, nerfstudio_form, edit)
    with pytest.warns(RunWarning) as caught:
        code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", ns, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{ns / 'transforms.json'} [aabb_scale]: no training ray "
                                                       "meets the scene box ")
    said = [str(w.message) for w in caught if "this camera is" in str(w.message)]
    assert len(said) == 1 and "[frames[2].transform_matrix]: this camera is 1" in said[0], said


@pytest.mark.parametrize(("edit", "needle"), [
    (lambda a: a.__setitem__((1, 15), 1e-300),
     "poses_bounds.npy [row 1 near]: near bound 1e-300 is too small for the scene's extent 8 (its farthest bound "
     "or camera coordinate): scaling it to 1 / bd_factor takes the scene past float32's range"),
    (lambda a: a.__setitem__((2, 4), 0.5), "poses_bounds.npy [row 2 hwf]: H, W must be at least one pixel, got "
                                           "[0.5, 16.0]"),
    (lambda a: a.__setitem__((0, 9), 1e308), "[images/im0.png]: image aspect 16x12 does not match "),
])
def test_poses_bounds_golden_cases(edit, needle, tmp_path, cli):
    scene = llff_scene(tmp_path / "llff", n=4)
    a = np.load(scene / "poses_bounds.npy")
    edit(a)
    np.save(scene / "poses_bounds.npy", a)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", tmp_path / "o",
                                                     *MICRO, "--datamanager.ndc", "off"])
    line = assert_one_line_error(code, err, "darenerf-train", needle)
    if "aspect" in needle:
        assert line.endswith(f"{scene / 'poses_bounds.npy'} row 0 hwf (1e+308x12)"), line


def test_complex_poses_bounds_are_refused(tmp_path, cli):
    scene = llff_scene(tmp_path / "llff", n=4)
    np.save(scene / "poses_bounds.npy", np.load(scene / "poses_bounds.npy").astype(np.complex64))
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", "poses_bounds.npy [dtype]: expected real numbers, got complex64")


@pytest.mark.parametrize("form", ["blender", "poses_bounds"])
def test_field_of_view_of_179_degrees_or_more_is_refused(form, dynamic_scene, tmp_path, cli):
    """A focal length of 1e-8 pixels is positive and finite, yet no perspective camera: on a video rig its
    world-space frustum box asked for planes larger than the memory. 179.5 degrees across the image is refused for
    every format."""
    import math

    if form == "blender":
        scene = dynamic_scene
        for split in ("train", "test"):
            path = scene / f"transforms_{split}.json"
            meta = json.loads(path.read_text())
            meta["camera_angle_x"] = math.radians(179.5)
            path.write_text(json.dumps(meta))
        method, where = "hexplane", f"{scene / 'transforms_train.json'} [camera_angle_x]"
    else:
        scene = llff_scene(tmp_path / "llff", n=4)
        a = np.load(scene / "poses_bounds.npy")
        a[1, 14] = 16 / 2 / math.tan(math.radians(179.5 / 2))  # W = 16
        np.save(scene / "poses_bounds.npy", a)
        method, where = "tensorf", f"{scene / 'poses_bounds.npy'} [focal length]"
    code, _, err = cli(train, "darenerf-train", [method, "--data", scene, "--output-dir", tmp_path / "o", *MICRO])
    assert_one_line_error(code, err, "darenerf-train", f"{where}: gives a field of view of 179 degrees or more across "
                                                       "the image")
