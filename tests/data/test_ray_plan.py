"""The ray-space decision (NDC or world space) and the background, taken from the scene's properties."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from darenerf_plugin.data.cameras import Cameras
from darenerf_plugin.data.datamanager import DataManagerConfig, distinct_camera_positions, plan_rays
from darenerf_plugin.data.dataparser import DataparserOutputs
from darenerf_plugin.data.images import ArraySource
from darenerf_plugin.errors import ConfigError


def rig(positions: np.ndarray, frames: int = 1) -> torch.Tensor:
    """Camera-to-world matrices looking down -z from ``positions``, each repeated ``frames`` times (a video)."""
    c2w = np.zeros((len(positions), 3, 4))
    c2w[:, :3, :3] = np.eye(3)
    c2w[:, :, 3] = positions
    return torch.from_numpy(np.repeat(c2w, frames, axis=0)).float()


def outputs(c2w: torch.Tensor, forward_facing: bool = True, has_alpha: bool = False) -> DataparserOutputs:
    n = len(c2w)
    full = lambda v: torch.full((n,), float(v))  # noqa: E731
    cams = Cameras(c2w=c2w, fx=full(8), fy=full(8), cx=full(4), cy=full(4),
                   width=torch.full((n,), 8, dtype=torch.int64), height=torch.full((n,), 8, dtype=torch.int64))
    return DataparserOutputs(
        images=ArraySource(np.zeros((n, 8, 8, 4 if has_alpha else 3), np.uint8)), cameras=cams,
        image_names=[f"im{i}" for i in range(n)], scene_box=torch.tensor([[-1.0, -1, -3], [1, 1, -1]]),
        near=0.5, far=4.0, has_alpha=has_alpha, forward_facing=forward_facing, family="llff", split="train",
        ndc_focal=8.0 if forward_facing else None,
        ndc_box=torch.tensor([[-1.5, -1.67, -1.0], [1.5, 1.67, 1.0]]) if forward_facing else None)


def grid_positions(n: int, spacing: float = 0.1) -> np.ndarray:
    return np.stack([np.arange(n) * spacing, np.zeros(n), np.zeros(n)], -1)


def test_distinct_positions_count_video_cameras_once():
    # 5 cameras x 30 frames share 5 centres; jitter far below the rig's extent merges, a real offset does not
    assert distinct_camera_positions(rig(grid_positions(5), frames=30)) == 5
    assert distinct_camera_positions(rig(np.zeros((4, 3)))) == 1
    pos = grid_positions(3)
    jittered = np.concatenate([pos, pos + 1e-9])
    assert distinct_camera_positions(rig(jittered)) == 3
    assert distinct_camera_positions(rig(np.concatenate([pos, pos + 0.05]))) == 6


@pytest.mark.parametrize("cameras, frames, ndc", [(10, 1, True), (21, 1, True), (9, 1, False), (5, 30, False)])
def test_auto_ndc_needs_enough_camera_positions(cameras, frames, ndc):
    plan = plan_rays(DataManagerConfig(), outputs(rig(grid_positions(cameras), frames)))
    assert plan.ndc is ndc
    if ndc:  # NDC: t in [0, 1] inside the NDC box
        assert (plan.near, plan.far) == (0.0, 1.0) and plan.box[1] == pytest.approx((1.5, 1.67, 1.0))
    else:  # the parser's world-space box and bounds; the note says why
        assert (plan.near, plan.far) == (0.5, 4.0) and plan.box[0] == (-1.0, -1.0, -3.0)
        assert f"only {cameras} distinct camera position" in plan.notes[0][2]


def test_forced_ndc_and_threshold_option():
    few = outputs(rig(grid_positions(5), 30))
    assert plan_rays(DataManagerConfig(ndc="on"), few).ndc
    assert plan_rays(DataManagerConfig(ndc_min_cameras=5), few).ndc
    assert not plan_rays(DataManagerConfig(ndc="off"), outputs(rig(grid_positions(30)))).ndc
    # never NDC for a capture that is not forward-facing, however many cameras
    assert not plan_rays(DataManagerConfig(), outputs(rig(grid_positions(30)), forward_facing=False)).ndc
    with pytest.raises(ConfigError, match="ndc-min-cameras"):
        plan_rays(DataManagerConfig(ndc_min_cameras=-1), few)


def test_background_only_for_images_with_alpha():
    assert plan_rays(DataManagerConfig(), outputs(rig(grid_positions(3)), has_alpha=True)).background == "white"
    assert plan_rays(DataManagerConfig(), outputs(rig(grid_positions(3)))).background is None


def test_shared_scenes_get_the_ray_space_their_camera_count_calls_for(shared_data):
    from darenerf_plugin.data_parsers.llff import LLFFDataParserConfig
    from darenerf_plugin.data_parsers.plenoptic import PlenopticDataParserConfig

    shelf = LLFFDataParserConfig(data=shared_data / "llff" / "shelf").setup().get_outputs("train")
    assert plan_rays(DataManagerConfig(), shelf).ndc  # 21 training views
    kitchen = PlenopticDataParserConfig(data=shared_data / "plenoptic" / "kitchen").setup()
    assert not plan_rays(DataManagerConfig(), kitchen.get_outputs("train")).ndc  # 5 training cameras


def test_evaluation_keeps_the_ray_space_the_run_was_trained_in(tmp_path):
    """A run records its ray space in the checkpoint; rebuilding it uses that one even when the automatic choice
    would now differ (here: the threshold edited in the saved config)."""
    from tests.data_parsers.test_llff import expected_bounds, make_rig, write_images, write_poses_bounds

    scene = tmp_path / "ff"
    c2w, pts = make_rig(12)
    bounds = expected_bounds(c2w, pts)
    names = [f"img{i:02d}.png" for i in range(12)]
    write_images(scene / "images", names)
    write_poses_bounds(scene / "poses_bounds.npy", c2w, bounds)
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "darenerf_plugin.cli.train", "tensorf", "--data", str(scene), "--output-dir",
           str(run), "--max-steps", "2", "--preset", "quick", "--device", "cpu", "--datamanager.ndc-min-cameras", "1"]
    subprocess.run(cmd, check=True, capture_output=True)
    components = json.loads((run / "components.json").read_text())
    assert {"component": "rays", "choice": "NDC"}.items() <= next(c for c in components if c["component"] == "rays").items()
    cfg = json.loads((run / "config.json").read_text())
    cfg["datamanager"]["ndc_min_cameras"] = 100
    (run / "config.json").write_text(json.dumps(cfg))

    from darenerf_plugin.engine.loading import load_run

    loaded = load_run(run, device="cpu")
    assert loaded.pipeline.datamanager.plan.ndc
    assert loaded.config.datamanager.ndc == "on"
    # the world-space box is said in the components only where the rays use it
    from darenerf_plugin.engine.pipeline import Pipeline

    assert "scene box" not in {c["component"] for c in components}
    world = dataclasses.replace(loaded.config, datamanager=dataclasses.replace(loaded.config.datamanager, ndc="off"))
    box = next(c for c in Pipeline(world, torch.device("cpu"), training=False).components if c.component == "scene box")
    assert "far 1.1 x the farthest" in box.why and "inside it" in box.why

    # a checkpoint written before ray spaces were recorded: NDC went to every forward-facing capture then
    path = run / "checkpoints" / "step-000000002.pt"
    data = torch.load(path, weights_only=True)
    del data["trainer"]["ndc"]
    torch.save(data, path)
    legacy = load_run(run, device="cpu")
    assert legacy.pipeline.datamanager.plan.ndc and legacy.config.datamanager.ndc_min_cameras == 0


def test_resume_refuses_another_ray_space_and_accepts_older_configs(tmp_path):
    """--resume with a setting that would change the ray space stops with one line naming the fix; a config
    saved before a field existed resumes with that field's default."""
    from tests.data_parsers.test_llff import expected_bounds, make_rig, write_images, write_poses_bounds

    scene = tmp_path / "ff"
    c2w, pts = make_rig(12)  # holdout every 8th: 10 training views
    write_images(scene / "images", [f"img{i:02d}.png" for i in range(12)])
    write_poses_bounds(scene / "poses_bounds.npy", c2w, expected_bounds(c2w, pts))
    run = tmp_path / "run"
    base = [sys.executable, "-m", "darenerf_plugin.cli.train", "tensorf", "--data", str(scene), "--output-dir",
            str(run), "--preset", "quick", "--device", "cpu", "--checkpoint-every", "1"]
    subprocess.run(base + ["--max-steps", "1"], check=True, capture_output=True)  # NDC: 10 >= 10 positions
    cfg = json.loads((run / "config.json").read_text())
    del cfg["datamanager"]["ndc_min_cameras"]  # as written by a version without the fields
    del cfg["dataparser"]["world_far_scale"]
    (run / "config.json").write_text(json.dumps(cfg))
    for path in (run / "checkpoints").glob("step-*.pt"):  # the checkpoints record the same config
        data = torch.load(path, weights_only=True)
        recorded = json.loads(data["config"])
        del recorded["dataparser"]["world_far_scale"]
        data["config"] = json.dumps(recorded)
        torch.save(data, path)
    # that version's box ended at the far bound: today's default 1.1 is another run, said by name
    res = subprocess.run(base + ["--max-steps", "2", "--resume"], capture_output=True, text=True)
    assert res.returncode != 0 and "Traceback" not in res.stderr and "world_far_scale" in res.stderr
    subprocess.run(base + ["--max-steps", "2", "--resume", "--dataparser.world-far-scale", "1"], check=True,
                   capture_output=True)
    assert (run / "checkpoints" / "step-000000002.pt").is_file()

    cfg = json.loads((run / "config.json").read_text())
    cfg["datamanager"]["ndc_min_cameras"] = 11
    (run / "config.json").write_text(json.dumps(cfg))
    res = subprocess.run(base + ["--max-steps", "3", "--resume", "--datamanager.ndc-min-cameras", "11",
                                 "--dataparser.world-far-scale", "1"], capture_output=True, text=True)
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert "trained with NDC rays" in res.stderr and "--datamanager.ndc on" in res.stderr
    assert not (run / "checkpoints" / "step-000000003.pt").exists()


@pytest.mark.parametrize("forward_facing", [True, False])
def test_cameras_at_one_position_warn_of_no_parallax(forward_facing):
    """A tripod capture (every camera at one centre) trains, but its depth is unconstrained: a warning line and a
    component say so; a rig with two positions, or a single image, says nothing."""
    import warnings

    from darenerf_plugin.errors import RunWarning

    with pytest.warns(RunWarning, match="all 4 training cameras of llff data sit at one position: no parallax"):
        plan = plan_rays(DataManagerConfig(), outputs(rig(np.zeros((4, 3))), forward_facing=forward_facing))
    assert ("parallax", "none", "all 4 training cameras at one position") in plan.notes
    for c2w in (rig(grid_positions(2), frames=3), rig(np.zeros((1, 3)))):
        with warnings.catch_warnings():
            warnings.simplefilter("error", RunWarning)
            plan = plan_rays(DataManagerConfig(), outputs(c2w, forward_facing=forward_facing))
        assert not any(n[0] == "parallax" for n in plan.notes)
