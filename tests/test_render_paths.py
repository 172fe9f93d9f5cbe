"""darenerf-render along camera paths with depth / accumulation outputs, darenerf-eval's render output, and the
TensorBoard test view, on a micro run (in-process: no subprocess start-up)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from darenerf_plugin.cli.evaluate import EvalArgs, main as eval_main
from darenerf_plugin.cli.render import RenderArgs, main as render_main
from darenerf_plugin.errors import ConfigError
from darenerf_plugin.launch import build_config

MICRO = ["--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096", "--model.grid.final-voxels", "13824",
         "--model.grid.upsample-steps", "2", "--model.occupancy.update-steps", "2", "--model.grid.time-init", "4",
         "--model.grid.time-final", "6", "--eval-images", "1", "--threads", "1", "--log-every", "1",
         "--eval-every", "1"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from conftest import write_blender_scene  # noqa: E402

    from darenerf_plugin.engine.trainer import Trainer

    root = tmp_path_factory.mktemp("paths")
    scene = write_blender_scene(root / "scene", dynamic=True)
    cfg = build_config("hexplane", ["--data", str(scene), "--max-steps", "3", *MICRO])
    cfg.output_dir = root / "run"
    return Trainer(cfg, quiet=True).train()


def test_orbit_with_depth_and_accumulation_and_its_saved_path(run):
    import imageio.v3 as iio

    written = render_main(RenderArgs(run=run, path="orbit", frames=3, width=12, outputs=("rgb", "depth",
                                                                                           "accumulation")))
    out = run / "renders"
    assert {p.name for p in written} >= {"orbit.mp4", "orbit_depth.mp4", "orbit.camera_path.json"}
    assert iio.imread(out / "orbit" / "00002.png").shape == (12, 12, 3)
    depth = np.load(out / "orbit" / "depth_raw" / "00000.npy")
    assert depth.shape == (12, 12) and depth.dtype == np.float32 and np.isfinite(depth).all()
    assert iio.imread(out / "orbit" / "depth" / "00000.png").shape == (12, 12, 3)
    assert iio.imread(out / "orbit" / "accumulation" / "00001.png").shape[:2] == (12, 12)
    path = json.loads((out / "orbit.camera_path.json").read_text())
    assert len(path["camera_path"]) == 3 and path["render_width"] == 12
    assert [e["render_time"] for e in path["camera_path"]] == pytest.approx([0, 0.5, 1])  # swept along the path
    # the saved path renders the same frames again (as a path made in a viewer would be)
    again = render_main(RenderArgs(run=run, path=str(out / "orbit.camera_path.json"), output=run / "again"))
    assert any(p.name == "orbit.camera_path.mp4" for p in again)
    for k in range(3):
        a = iio.imread(out / "orbit" / f"{k:05d}.png").astype(int)
        b = iio.imread(run / "again" / "orbit.camera_path" / f"{k:05d}.png").astype(int)
        assert np.abs(a - b).max() <= 1


def test_spiral_interpolate_fixed_time_and_png16_depth(run):
    import imageio.v3 as iio

    render_main(RenderArgs(run=run, path="spiral", frames=2, height=8, outputs=("depth",), depth_format="png16",
                           time="fixed", fixed_time=0.25))
    raw = iio.imread(run / "renders" / "spiral" / "depth_raw" / "00001.png")
    assert raw.dtype == np.uint16 and raw.shape == (8, 8)
    times = [e["render_time"] for e in json.loads((run / "renders" / "spiral.camera_path.json").read_text())
             ["camera_path"]]
    assert times == [0.25, 0.25]
    render_main(RenderArgs(run=run, path="interpolate", frames=4))
    assert len(list((run / "renders" / "interpolate").glob("*.png"))) == 4
    with pytest.raises(ConfigError, match="neither spiral, orbit, interpolate nor a camera-path JSON"):
        render_main(RenderArgs(run=run, path="circle"))


def test_eval_writes_the_renders_it_scores(run, tmp_path):
    out = eval_main(EvalArgs(run=run, output=tmp_path / "eval.json", render_output=tmp_path / "r",
                             outputs=("rgb", "depth")))
    ev = json.loads(out.read_text())
    names = [r["name"] for r in ev["images"]]
    assert sorted(p.name for p in (tmp_path / "r" / "test").glob("*_gt.png")) == sorted(
        n.replace(".png", "_gt.png") for n in names)
    assert len(list((tmp_path / "r" / "test" / "depth_raw").glob("*.npy"))) == len(names)
    # the written render is the scored one: its PSNR against the written ground truth is the reported one
    import imageio.v3 as iio

    a = iio.imread(tmp_path / "r" / "test" / names[0]).astype(np.float64) / 255
    b = iio.imread(tmp_path / "r" / "test" / names[0].replace(".png", "_gt.png")).astype(np.float64) / 255
    psnr = -10 * math.log10(((a - b) ** 2).mean())
    assert psnr == pytest.approx(ev["images"][0]["psnr"], abs=0.3)  # 8-bit rounding of both images


def test_tensorboard_gets_the_test_view_at_each_evaluation(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"images": 0})
    acc.Reload()
    images = acc.Images("test_view")
    assert [e.step for e in images][:2] == [1, 2]
    # rgb | depth | error side by side: three 16-px panels
    assert images[0].width == 3 * 16 and images[0].height == 16
