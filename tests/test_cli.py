"""The console scripts end to end in subprocesses: train -> eval -> render -> resume, list, and clear errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

MICRO = ["--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096", "--model.grid.final-voxels",
         "13824", "--model.grid.upsample-steps", "2", "--model.occupancy.update-steps", "2",
         "--model.grid.time-init", "4", "--model.grid.time-final", "6", "--eval-images", "1", "--threads", "1",
         "--log-every", "1"]


def run(*args, check=True):
    exe = Path(sys.executable).parent / args[0]
    proc = subprocess.run([str(exe), *map(str, args[1:])], capture_output=True, text=True, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"{args[0]} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def test_train_eval_render_resume(dynamic_scene, tmp_path):
    out = tmp_path / "run"
    run("darenerf-train", "hexplane", "--data", dynamic_scene, "--output-dir", out, "--max-steps", 4,
        "--checkpoint-every", 2, *MICRO)
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["step-000000002.pt", "step-000000004.pt"]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["method_name"] == "hexplane" and cfg["model"]["field"]["planes"]["_type"] == "planes/dense"

    run("darenerf-eval", "--run", out)
    ev = json.loads((out / "eval.json").read_text())
    assert ev["steps"] == 4 and ev["num_images"] == 2 and len(ev["images"]) == 2
    for key in ("psnr", "ssim", "dssim", "lpips_alex", "lpips_vgg"):
        assert key in ev["results"] and f"{key}_std" in ev["results"]
    assert ev["results"]["model_bytes"] > 0 and ev["train_seconds"] > 0

    run("darenerf-render", "--run", out, "--sweep-frames", 3)
    assert (out / "renders" / "test.mp4").stat().st_size > 0
    assert (out / "renders" / "time_sweep.mp4").stat().st_size > 0
    assert len(list((out / "renders" / "test").glob("r_*_gt.png"))) == 2

    # the same folder without --resume is refused and nothing is written
    before = sorted(p.name for p in out.rglob("*"))
    proc = run("darenerf-train", "hexplane", "--data", dynamic_scene, "--output-dir", out, "--max-steps", 4,
               *MICRO, check=False)
    assert proc.returncode == 2 and "already holds a run" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in out.rglob("*")) == before

    run("darenerf-train", "hexplane", "--data", dynamic_scene, "--output-dir", out, "--max-steps", 6,
        "--checkpoint-every", 2, "--resume", *MICRO)
    steps = [json.loads(x)["step"] for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert 5 in steps and 6 in steps and (out / "checkpoints" / "step-000000006.pt").is_file()
    assert "resumed from step-000000004.pt" in (out / "events.log").read_text()


def test_method_that_cannot_serve_the_scene(static_scene, dynamic_scene):
    proc = run("darenerf-train", "hexplane", "--data", static_scene, check=False)
    assert proc.returncode == 2 and "use tensorf" in proc.stderr and proc.stderr.count("\n") == 1
    proc = run("darenerf-train", "tensorf", "--data", dynamic_scene, check=False)
    assert proc.returncode == 2 and "use hexplane" in proc.stderr


def test_list_and_help():
    out = run("darenerf-list", "--components").stdout
    for name in ("hexplane", "tensorf", "blender", "dense", "plane-field", "radiance"):
        assert name in out
    helptext = run("darenerf-train", "hexplane", "--help").stdout
    assert "--model.field.planes" in helptext or "model.field" in helptext
    assert "--max-steps" in helptext and "--resume" in helptext


@pytest.mark.parametrize("args,needle", [
    (["hexplane"], "--data DIR is required"),
    (["nosuchmethod", "--data", "."], "unknown method 'nosuchmethod'"),
    (["hexplane", "--data", "/nonexistent/folder"], "does not exist"),
])
def test_usage_errors(args, needle):
    proc = run("darenerf-train", *args, check=False)
    assert proc.returncode == 2 and needle in proc.stderr and "Traceback" not in proc.stderr
