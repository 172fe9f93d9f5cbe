"""A scene whose training images all carry one time is still: it trains as a static scene (no time planes), and
the methods that need times say why they refuse it. The data decides, not the file format."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
import torch

from darenerf_plugin.data.scene import SceneInfo
from darenerf_plugin.engine.pipeline import Pipeline
from darenerf_plugin.errors import MethodSceneMismatch, RunWarning
from darenerf_plugin.launch import build_config, scene_info


def _set_times(scene: Path, split: str, times) -> None:
    path = scene / f"transforms_{split}.json"
    meta = json.loads(path.read_text())
    for frame, t in zip(meta["frames"], times(len(meta["frames"]))):
        frame["time"] = t
    path.write_text(json.dumps(meta))


@pytest.fixture
def still_scene(dynamic_scene: Path) -> Path:
    """The dynamic fixture with every frame of every split at time 0.5."""
    for split in ("train", "val", "test"):
        _set_times(dynamic_scene, split, lambda n: [0.5] * n)
    return dynamic_scene


def test_one_time_is_a_static_scene(still_scene):
    info: SceneInfo = scene_info(still_scene)
    assert (info.dynamic, info.num_times, info.kind) == (False, 1, "static")
    assert info.kind_why == "all 6 training images have time 0.5"


def test_two_times_stay_dynamic(dynamic_scene):
    _set_times(dynamic_scene, "train", lambda n: [float(i % 2) for i in range(n)])
    info = scene_info(dynamic_scene)
    assert (info.dynamic, info.num_times, info.kind_why) == (True, 2, "")


def test_a_still_scene_builds_no_time_planes_and_says_why(still_scene):
    cfg = build_config("darenerf", ["--data", str(still_scene), "--max-steps", "2"])
    pipe = Pipeline(cfg, torch.device("cpu"), training=False)
    assert pipe.train.cameras.times is None and pipe.test.cameras.times is None
    assert not pipe.model.field.dynamic and pipe.model.field.lines is not None  # TensoRF VM: planes x lines
    notes = {c.component: c.why for c in pipe.components}
    assert notes["times"] == ("all 6 training images have time 0.5: a still scene, trained as a static one "
                              "(no time planes)")
    assert notes["field"].startswith("static scene")


def test_a_time_method_refuses_a_still_scene_naming_the_times(still_scene):
    with pytest.raises(MethodSceneMismatch, match=r"is a static scene \(all 6 training images have time 0\.5\); "
                                                  r"use tensorf"):
        build_config("hexplane", ["--data", str(still_scene)])


def test_test_times_other_than_the_one_training_time_are_warned_about(still_scene):
    _set_times(still_scene, "test", lambda n: [0.25] * n)
    cfg = build_config("darenerf", ["--data", str(still_scene), "--max-steps", "2"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pipe = Pipeline(cfg, torch.device("cpu"), training=False)
    msgs = [str(w.message) for w in caught if issubclass(w.category, RunWarning)]
    assert any("the test split has times other than the training split's one time 0.5" in m for m in msgs), msgs
    assert pipe.test.cameras.times is None


def test_test_split_without_times_is_fine_for_a_still_scene(still_scene):
    """Before the rule this was refused ("the test split has no times"): a still scene needs none."""
    path = still_scene / "transforms_test.json"
    meta = json.loads(path.read_text())
    for frame in meta["frames"]:
        frame.pop("time")
    path.write_text(json.dumps(meta))
    cfg = build_config("darenerf", ["--data", str(still_scene), "--max-steps", "2"])
    assert Pipeline(cfg, torch.device("cpu"), training=False).test.cameras.times is None
