"""Bad input at the CLI: one line naming the file and the field (or frame), exit status 2, no traceback, nothing
written. Each case builds a broken dataset in tmp_path and runs ``darenerf-train`` on it."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from darenerf_plugin.cli.train import entrypoint


def _edit_json(scene: Path, split: str, fn) -> Path:
    path = scene / f"transforms_{split}.json"
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta))
    return path


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _frame(i):
    return lambda m: m["frames"][i]


def _set(i, key, value):
    return lambda m: m["frames"][i].__setitem__(key, value)


def _scale_matrix(m):
    t = np.array(m["frames"][1]["transform_matrix"])
    t[:3, :3] *= 1.5
    m["frames"][1]["transform_matrix"] = t.tolist()


def _reflect(m):
    t = np.array(m["frames"][2]["transform_matrix"])
    t[:3, 0] *= -1
    m["frames"][2]["transform_matrix"] = t.tolist()


def _nan_matrix(m):
    m["frames"][0]["transform_matrix"][0][3] = float("nan")


def _resize_image(scene):
    import imageio.v3 as iio

    iio.imwrite(scene / "train" / "r_3.png", np.zeros((8, 16, 4), np.uint8))


def _first_image_small(scene):
    import imageio.v3 as iio

    iio.imwrite(scene / "train" / "r_0.png", np.zeros((8, 16, 4), np.uint8))


def _rgb_image(scene):
    import imageio.v3 as iio

    iio.imwrite(scene / "train" / "r_2.png", np.zeros((16, 16, 3), np.uint8))


def _truncate_png(scene):
    p = scene / "train" / "r_4.png"
    p.write_bytes(p.read_bytes()[:60])


# (id, breaker(scene) -> None, text that must appear in the error line)
CASES = [
    ("malformed_json", lambda s: _write(s / "transforms_train.json", '{"camera_angle_x": 0.7, "frames": [}'),
     "transforms_train.json: not valid JSON"),
    ("truncated_json", lambda s: _write(s / "transforms_train.json",
                                        (s / "transforms_train.json").read_text()[:200]), "not valid JSON"),
    ("json_not_an_object", lambda s: _write(s / "transforms_train.json", "[1, 2]"), "top level must be a JSON object"),
    ("binary_json", lambda s: (s / "transforms_train.json").write_bytes(b"\xff\xfe\x00garbage"), "transforms_train.json"),
    ("missing_camera_angle", lambda s: _edit_json(s, "train", lambda m: m.pop("camera_angle_x")),
     "[camera_angle_x]: missing"),
    ("camera_angle_not_a_number", lambda s: _edit_json(s, "train", lambda m: m.__setitem__("camera_angle_x", "wide")),
     "[camera_angle_x]: expected a finite number"),
    ("camera_angle_out_of_range", lambda s: _edit_json(s, "train", lambda m: m.__setitem__("camera_angle_x", 4.0)),
     "[camera_angle_x]: must be in (0, pi)"),
    ("no_frames", lambda s: _edit_json(s, "train", lambda m: m.__setitem__("frames", [])), "[frames]: missing or empty"),
    ("frame_without_file_path", lambda s: _edit_json(s, "train", lambda m: m["frames"][2].pop("file_path")),
     "[frames[2].file_path]: missing"),
    ("missing_image", lambda s: (s / "train" / "r_1.png").unlink(), "r_1.png [transforms_train.json frames[1].file_path]: image file is missing"),
    ("path_leaves_dataset", lambda s: _edit_json(s, "train", _set(0, "file_path", "../../../etc/passwd")),
     "leaves the dataset folder"),
    ("absolute_path", lambda s: _edit_json(s, "train", _set(0, "file_path", "/etc/hostname")),
     "absolute path"),
    ("matrix_wrong_shape", lambda s: _edit_json(s, "train", _set(3, "transform_matrix", [[1, 0, 0], [0, 1, 0]])),
     "[frames[3].transform_matrix]: expected 4x4"),
    ("matrix_not_numbers", lambda s: _edit_json(s, "train", _set(3, "transform_matrix", "identity")),
     "[frames[3].transform_matrix]"),
    ("matrix_not_rigid", lambda s: _edit_json(s, "train", _scale_matrix),
     "[frames[1].transform_matrix]: not a rigid motion"),
    ("matrix_reflection", lambda s: _edit_json(s, "train", _reflect), "[frames[2].transform_matrix]: not a rigid motion"),
    ("matrix_nan", lambda s: _edit_json(s, "train", _nan_matrix), "[frames[0].transform_matrix]: holds NaN"),
    ("mixed_image_sizes", _resize_image, "train/r_3.png [transforms_train.json frames[3]]: image is 16x8 but 5 of "
     "the 6 images (e.g. r_0.png) are 16x16"),
    # the odd image is named against the majority, also when it is the first one
    ("first_image_odd_size", _first_image_small, "train/r_0.png [transforms_train.json frames[0]]: image is 16x8 "
     "but 5 of the 6 images (e.g. r_1.png) are 16x16"),
    ("mixed_alpha", _rgb_image, "r_2.png [transforms_train.json frames[2]]: image has 3 channels but 5 of the 6 "
     "images (e.g. r_0.png) have an alpha channel"),
    ("corrupt_image", lambda s: (s / "train" / "r_5.png").write_bytes(b"not a png at all"), "r_5.png"),
    ("truncated_image", _truncate_png, "r_4.png"),
]

DYNAMIC_CASES = [
    ("time_outside_unit_interval", lambda s: _edit_json(s, "train", _set(2, "time", 1.5)),
     "[frames[2].time]: must be in [0, 1]"),
    ("time_missing_on_some_frames", lambda s: _edit_json(s, "train", lambda m: m["frames"][4].pop("time")),
     "[frames[4].time]: missing while other frames have a time"),
    ("time_not_a_number", lambda s: _edit_json(s, "train", _set(1, "time", "noon")),
     "[frames[1].time]: expected a finite number"),
]


def _expect_clean_failure(capsys, argv, needle, out_dir: Path):
    with pytest.raises(SystemExit) as exc:
        entrypoint(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert exc.value.code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith("darenerf-train: error: ") and needle in lines[0], lines[0]
    assert "Traceback" not in err
    assert not out_dir.exists(), "a failed run must write nothing"


@pytest.mark.parametrize("name,breaker,needle", CASES, ids=[c[0] for c in CASES])
def test_static_bad_input(name, breaker, needle, static_scene, tmp_path, capsys):
    breaker(static_scene)
    out = tmp_path / "out"
    _expect_clean_failure(capsys, ["darenerf", "--data", str(static_scene), "--output-dir", str(out)], needle, out)


@pytest.mark.parametrize("name,breaker,needle", DYNAMIC_CASES, ids=[c[0] for c in DYNAMIC_CASES])
def test_dynamic_bad_input(name, breaker, needle, dynamic_scene, tmp_path, capsys):
    breaker(dynamic_scene)
    out = tmp_path / "out"
    _expect_clean_failure(capsys, ["hexplane", "--data", str(dynamic_scene), "--output-dir", str(out)], needle, out)


def test_folder_in_no_known_format(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "notes.txt").write_text("hello")
    _expect_clean_failure(capsys, ["darenerf", "--data", str(tmp_path / "data"), "--output-dir", str(tmp_path / "o")],
                          "no registered dataparser recognises this folder", tmp_path / "o")


@pytest.mark.parametrize("files,needle", [
    (["cam00.mp4", "cam01.mp4"], "it holds 2 camNN.mp4 video(s) but no poses_bounds.npy (plenoptic)"),
    (["transforms_test.json", "transforms_val.json"],
     "it holds transforms_test.json, transforms_val.json but no transforms_train.json (blender)"),
    (["images/a.png"], "images/ but neither poses_bounds.npy nor a COLMAP model in sparse/0 (darenerf-process "
                       "makes one) (llff)"),
    (["transforms.json"], "it holds transforms.json without frames or camera intrinsics (nerfstudio)"),
], ids=["videos_without_poses", "blender_without_train_split", "images_without_poses", "foreign_transforms"])
def test_folder_missing_one_file_says_which(files, needle, tmp_path, capsys):
    """A folder that has part of a format gets the missing file named, not only "no format matched"."""
    data = tmp_path / "data"
    for name in files:
        (data / name).parent.mkdir(parents=True, exist_ok=True)
        (data / name).write_text("{}")
    _expect_clean_failure(capsys, ["darenerf", "--data", str(data), "--output-dir", str(tmp_path / "o")],
                          needle, tmp_path / "o")


def test_bad_flag_value(static_scene, tmp_path, capsys):
    out = tmp_path / "out"
    _expect_clean_failure(capsys, ["tensorf", "--data", str(static_scene), "--output-dir", str(out),
                                   "--datamanager.train-fraction", "0"], "train-fraction must be in (0, 1]", out)


def test_output_folder_holding_another_run(static_scene, dynamic_scene, tmp_path):
    """Subprocess, as a user runs it: a folder with another run's config is refused and left untouched."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "config.json").write_text(json.dumps({"method_name": "tensorf", "max_steps": 3}))
    exe = Path(sys.executable).parent / "darenerf-train"
    proc = subprocess.run([str(exe), "darenerf", "--data", str(dynamic_scene), "--output-dir", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "already holds a run (tensorf)" in proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == ["config.json"]
    proc = subprocess.run([str(exe), "darenerf", "--data", str(dynamic_scene), "--output-dir", str(out), "--resume"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "holds a different run" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["config.json"]
