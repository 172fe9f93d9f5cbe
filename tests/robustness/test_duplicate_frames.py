"""One image listed twice in one split with two poses (Blender / D-NeRF JSON, nerfstudio transforms.json) is refused
with one line naming the JSON file, frames[i].file_path and both indices, with one pose it is a warning; a test split that is the training split is a warning
(some datasets evaluate on their training views on purpose), not an error."""

import json
import shutil

import pytest

from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.data.dataparser import check_splits
from darenerf_plugin.data_parsers.blender import BlenderDataParserConfig
from darenerf_plugin.data_parsers.nerfstudio import NerfstudioDataParserConfig
from darenerf_plugin.errors import DataError, RunWarning

from .conftest import MICRO, assert_one_line_error, tree


def _edit(path, fn):
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta))


def _same_file(meta, a, b, *, other_pose: bool):
    frames = meta["frames"]
    pose = frames[b]["transform_matrix"]
    frames[b] = dict(frames[a], transform_matrix=pose if other_pose else frames[a]["transform_matrix"])


@pytest.mark.parametrize("scene_kind", ["static_scene", "dynamic_scene"])
def test_blender_and_dnerf_frames_naming_one_image_are_refused(scene_kind, request, tmp_path, cli):
    scene = request.getfixturevalue(scene_kind)
    _edit(scene / "transforms_train.json", lambda m: _same_file(m, 0, 2, other_pose=True))
    out = tmp_path / "run"
    code, _, err = cli(train, "darenerf-train", ["tensorf" if scene_kind == "static_scene" else "hexplane",
                                                 "--data", scene, "--output-dir", out, *MICRO, "--max-steps", "1"])
    assert_one_line_error(code, err, "darenerf-train",
                          f"{scene / 'transforms_train.json'} [frames[2].file_path]: names the same image as "
                          "frames[0] (train/r_0.png) with another transform_matrix")
    assert tree(out) == []


def test_an_image_listed_twice_with_one_pose_is_a_warning_and_kept(static_scene):
    # "./train/r_1" and "train/r_1.png" are one file
    _edit(static_scene / "transforms_test.json",
          lambda m: (_same_file(m, 1, 0, other_pose=False), m["frames"][0].update(file_path="test/r_1.png")))
    with pytest.warns(RunWarning) as caught:
        out = BlenderDataParserConfig(data=static_scene).setup().get_outputs("test")
    lines = [str(w.message) for w in caught if "same image" in str(w.message)]
    assert lines == [f"{static_scene / 'transforms_test.json'} [frames[1].file_path]: names the same image as "
                     "frames[0] (test/r_1.png) with the same pose: that view trains more often than the others"]
    assert sum(n.startswith("r_1") for n in out.image_names) == 2, out.image_names  # kept as the file lists them


def test_nerfstudio_frames_naming_one_image_are_refused(static_scene, tmp_path, nerfstudio_form):
    ns = nerfstudio_form(static_scene, tmp_path / "ns")
    _edit(ns / "transforms.json", lambda m: _same_file(m, 1, 4, other_pose=True))
    with pytest.raises(DataError) as err:
        NerfstudioDataParserConfig(data=ns).setup().get_outputs("train")
    assert str(err.value).startswith(f"{ns / 'transforms.json'} [frames[4].file_path]: names the same image as "
                                     "frames[1] (train/r_1.png) with another transform_matrix")


def _check_splits(config):
    parser = config.setup()
    check_splits(parser.get_outputs("train"), parser.get_outputs("test"))


def test_a_test_split_identical_to_the_training_split_is_a_warning(static_scene, tmp_path, nerfstudio_form):
    ns = nerfstudio_form(static_scene, tmp_path / "ns")
    shutil.copy(static_scene / "transforms_train.json", static_scene / "transforms_test.json")
    with pytest.warns(RunWarning) as caught:
        _check_splits(BlenderDataParserConfig(data=static_scene))
    lines = [str(w.message) for w in caught if "same" in str(w.message)]
    assert lines == [f"{static_scene / 'transforms_test.json'}: the test split holds the same 6 images as the "
                     "training split (transforms_train.json): its scores measure the fit of the training views, not "
                     "novel views"]
    _edit(ns / "transforms.json", lambda m: m.update(test_filenames=list(reversed(m["train_filenames"]))))
    with pytest.warns(RunWarning, match="the test split holds the same 6 images as the training split"):
        _check_splits(NerfstudioDataParserConfig(data=ns))


def test_distinct_splits_give_no_warning(static_scene, recwarn):
    _check_splits(BlenderDataParserConfig(data=static_scene))
    assert not [w for w in recwarn if "same" in str(w.message)]


def test_train_with_the_training_split_as_test_split_warns_and_trains(static_scene, tmp_path, cli):
    shutil.copy(static_scene / "transforms_train.json", static_scene / "transforms_test.json")
    with pytest.warns(RunWarning, match="the test split holds the same 6 images as the training split") as caught:
        code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", static_scene, "--output-dir",
                                                     tmp_path / "run", *MICRO, "--max-steps", "1"])
    assert code == 0, err
    assert (tmp_path / "run" / "checkpoints" / "step-000000001.pt").is_file()
    assert len([w for w in caught if "same 6 images" in str(w.message)]) == 1
    assert "\n" not in str(next(w.message for w in caught if "same 6 images" in str(w.message)))
