"""darenerf-render checks everything before the first frame: render sizes (flags or a camera path's) that cannot be
allocated, --sweep-view, --width without --path, camera-path poses that are not rigid motions and render_time on
some cameras only; a failed allocation is one line; eval / render / export on a run whose only checkpoint is
damaged say that there is no other checkpoint, in one line."""

import json
import shutil
import warnings

import numpy as np
import pytest

from darenerf_plugin.cli import evaluate, export, render
from darenerf_plugin.cli.common import allocation_failure
from darenerf_plugin.engine import camera_paths as cp
from darenerf_plugin.errors import DataError, RunWarning

from .conftest import MICRO, assert_one_line_error, tree

TIME_GRID = ["--model.grid.time-init", "4", "--model.grid.time-final", "6"]
CPU_ALLOCATION_FAILURE = ("[enforce fail at alloc_cpu.cpp:127] err == 0. DefaultCPUAllocator: can't allocate memory: "
                          "you tried to allocate 80000000000 bytes. Error code 12 (Cannot allocate memory)")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A dynamic run (2 test views) trained 2 steps, with one checkpoint."""
    import importlib.util
    from pathlib import Path

    from darenerf_plugin.engine.trainer import Trainer
    from darenerf_plugin.launch import build_config

    spec = importlib.util.spec_from_file_location("_fixtures", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    root = tmp_path_factory.mktemp("render_inputs")
    scene = mod.write_blender_scene(root / "scene", dynamic=True)
    cfg = build_config("hexplane", ["--data", str(scene), "--max-steps", "2", *MICRO, *TIME_GRID])
    cfg.output_dir = root / "run"
    return Trainer(cfg, quiet=True).train()


@pytest.fixture
def run(trained, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(trained, copy)
    return copy


def _path_json(tmp_path, name="path.json", times=True, **top):
    """A two-camera path looking at the scene from radius 4 (an identity rotation looks down -z)."""
    entries = []
    for i in range(2):
        m = np.eye(4)
        m[:3, 3] = [0.1 * i, 0.0, 4.0]
        entries.append({"camera_to_world": m.reshape(-1).tolist(), "fov": 40.0, "aspect": 1.0})
        if times:
            entries[-1]["render_time"] = i / 1
    meta = {"camera_type": "perspective", "render_width": 8, "render_height": 8, "seconds": 1.0,
            "camera_path": entries, **top}
    f = tmp_path / name
    f.write_text(json.dumps(meta))
    return f, meta


def _render(cli, argv):
    return cli(render.entrypoint, "darenerf-render", argv)


# ------------------------------------------------------------------------------------------------ render sizes
def test_a_huge_flag_size_is_one_line_before_anything_is_written(run, tmp_path, cli):
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--path", "orbit", "--frames", "2", "--width", "100000",
                                 "--height", "100000", "--output", out])
    assert_one_line_error(code, err, "darenerf-render", "--width / --height: 100000x100000 is 10000000000 pixels "
                                                        "per frame, over the 134217728 a frame may have")
    assert not out.exists()


def test_a_huge_camera_path_size_names_the_file_and_its_fields(run, tmp_path, cli):
    f, _ = _path_json(tmp_path, render_width=100000, render_height=100000)
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--path", f, "--output", out])
    assert_one_line_error(code, err, "darenerf-render", f"{f} [render_width/render_height]: 100000x100000 is "
                                                        "10000000000 pixels per frame")
    assert not out.exists()


def test_a_size_beyond_the_machines_memory_is_refused(run, tmp_path, cli, monkeypatch):
    from darenerf_plugin.engine import render as engine_render

    monkeypatch.setattr(engine_render, "physical_memory", lambda: 1 << 30)
    f, _ = _path_json(tmp_path, render_width=4000, render_height=4000)
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--path", f, "--output", out])
    assert_one_line_error(code, err, "darenerf-render", f"{f} [render_width/render_height]: 4000x4000 frames need "
                                                        "about 8.9 GiB of memory each but the machine has 1.0 GiB")
    code, _, err = _render(cli, ["--run", run, "--path", f, "--width", "2000", "--output", out])
    assert_one_line_error(code, err, "darenerf-render", "--width / --height: 2000x2000 frames need about 2.2 GiB")
    assert not out.exists()
    # what fits renders
    code, _, err = _render(cli, ["--run", run, "--path", f, "--width", "6", "--output", out])
    assert code == 0, err


@pytest.mark.parametrize(("message", "line"), [
    (CPU_ALLOCATION_FAILURE, "out of memory: an allocation of 74.5 GiB failed"),
    ("CUDA out of memory. Tried to allocate 2.00 GiB. GPU 0 has a total capacity of 79.1 GiB",
     "out of GPU memory: an allocation of 2.00 GiB failed"),
])
def test_torch_allocation_failures_read_as_one_line(message, line):
    assert allocation_failure(RuntimeError(message)) == line


def test_other_errors_are_no_allocation_failures():
    assert allocation_failure(MemoryError("Unable to allocate 74.5 GiB for an array with shape (10000000000,) and "
                                          "data type float64")) == "out of memory: an allocation of 74.5 GiB failed"
    assert allocation_failure(MemoryError()) == "out of memory"
    assert allocation_failure(RuntimeError("shape mismatch")) is None
    assert allocation_failure(ValueError("out of memory")) is None


def test_an_allocation_failure_mid_render_is_one_line_and_keeps_the_frames_written(run, tmp_path, cli, monkeypatch):
    import imageio.v3 as iio

    from darenerf_plugin.data.datamanager import DataManager

    real, calls = DataManager.rays_for_camera, []

    def fail_second(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError(CPU_ALLOCATION_FAILURE)
        return real(self, *a, **k)

    monkeypatch.setattr(DataManager, "rays_for_camera", fail_second)
    f, _ = _path_json(tmp_path)
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--path", f, "--output", out])
    assert_one_line_error(code, err, "darenerf-render", "out of memory: an allocation of 74.5 GiB failed")
    assert iio.imread(out / "path" / "00000.png").shape == (8, 8, 3)  # the frame rendered before is complete
    assert sorted(p.name for p in out.rglob("*")) == ["00000.png", "path"]  # no torn video


def test_a_bug_is_still_a_traceback(run, tmp_path, cli, monkeypatch):
    from darenerf_plugin.data.datamanager import DataManager

    def broken(self, *a, **k):
        raise RuntimeError("shape mismatch")

    monkeypatch.setattr(DataManager, "rays_for_camera", broken)
    f, _ = _path_json(tmp_path)
    with pytest.raises(RuntimeError, match="shape mismatch"):
        _render(cli, ["--run", run, "--path", f, "--output", tmp_path / "out"])


# ------------------------------------------------------------------------------------------------ flags
def test_sweep_view_out_of_range_is_refused_before_any_test_view_is_rendered(run, tmp_path, cli):
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--sweep-view", "99", "--sweep-frames", "2", "--output", out])
    assert_one_line_error(code, err, "darenerf-render", "--sweep-view must be in [0, 1], got 99")
    assert not out.exists()


@pytest.mark.parametrize("flags,needle", [
    (["--fps", "nan"], "--fps must be a finite number, got nan"),
    (["--fps", "inf"], "--fps must be a finite number, got inf"),
    (["--depth-png-scale", "nan"], "--depth-png-scale must be a finite number, got nan"),
])
def test_non_finite_flags_are_refused_before_the_first_frame(run, tmp_path, cli, flags, needle):
    """A NaN fps passed the positivity check and failed in the video writer after the first frame was written; a NaN
    depth scale wrote all-zero depth images."""
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--path", "orbit", "--frames", "2", "--width", "8", "--height", "8",
                                 "--output", out, *flags])
    assert_one_line_error(code, err, "darenerf-render", needle)
    assert not out.exists()


def test_the_summary_names_the_videos_written(run, tmp_path, cli):
    out = tmp_path / "out"
    code, stdout, err = _render(cli, ["--run", run, "--path", "orbit", "--frames", "2", "--width", "8", "--height",
                                      "8", "--outputs", "depth", "--output", out])
    assert code == 0, err
    videos = sorted(p.name for p in out.glob("*.mp4"))
    assert videos == ["orbit_depth.mp4"]
    last = stdout.strip().splitlines()[-1]
    assert last.endswith(f"and {out / 'orbit_depth.mp4'}"), last


@pytest.mark.parametrize("flag", ["--width", "--height"])
def test_a_size_without_path_is_refused(run, tmp_path, cli, flag):
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, flag, "60", "--output", out])
    assert_one_line_error(code, err, "darenerf-render", "--width / --height apply to --path renders only; the test "
                                                        "views render at the size of their images")
    assert not out.exists()


# ------------------------------------------------------------------------------------------------ camera paths
def _set_c2w(meta, i, fn):
    m = np.asarray(meta["camera_path"][i]["camera_to_world"], dtype=float).reshape(4, 4)
    meta["camera_path"][i]["camera_to_world"] = fn(m).reshape(-1).tolist()


def _last_row(m):
    m[3] = [0, 0, 5, 0]
    return m


def _scaled(m):
    m[:3, :3] *= 2
    return m


def _mirrored(m):
    m[:3, 0] *= -1
    return m


def _sheared(m):
    m[0, 1] = 0.3
    return m


@pytest.mark.parametrize(("change", "needle"), [
    (lambda meta: _set_c2w(meta, 1, _last_row),
     "[camera_path[1].camera_to_world]: last row must be [0, 0, 0, 1], got [0.0, 0.0, 5.0, 0.0]"),
    (lambda meta: _set_c2w(meta, 0, _scaled), "[camera_path[0].camera_to_world]: not a rigid motion: rotation "
                                              "part is not orthonormal"),
    (lambda meta: _set_c2w(meta, 1, _sheared), "[camera_path[1].camera_to_world]: not a rigid motion"),
    (lambda meta: _set_c2w(meta, 0, _mirrored), "[camera_path[0].camera_to_world]: not a rigid motion: rotation "
                                                "part is a reflection"),
    (lambda meta: meta["camera_path"][0].pop("render_time"),
     "[camera_path[0].render_time]: missing while camera_path[1] has one: give every camera a render_time, or none"),
])
def test_camera_path_poses_and_times_are_checked(tmp_path, change, needle):
    f, meta = _path_json(tmp_path)
    change(meta)
    f.write_text(json.dumps(meta))
    with pytest.raises(DataError) as err:
        cp.read_camera_path(f)
    assert str(err.value).startswith(f"{f} "), err.value
    assert needle in str(err.value)


def test_camera_paths_with_times_on_every_camera_or_none_read(tmp_path):
    f, _ = _path_json(tmp_path)
    np.testing.assert_allclose(cp.read_camera_path(f).times, [0, 1])
    f, _ = _path_json(tmp_path, times=False)
    assert cp.read_camera_path(f).times is None


def test_a_bad_camera_path_fails_the_render_before_anything_is_written(run, tmp_path, cli):
    f, meta = _path_json(tmp_path)
    _set_c2w(meta, 1, _last_row)
    f.write_text(json.dumps(meta))
    out = tmp_path / "out"
    code, _, err = _render(cli, ["--run", run, "--path", f, "--output", out])
    assert_one_line_error(code, err, "darenerf-render", f"{f} [camera_path[1].camera_to_world]: last row")
    assert not out.exists()


# ------------------------------------------------------------------------------------------------ checkpoints
def _ckpt(run, step):
    return run / "checkpoints" / f"step-{step:09d}.pt"


@pytest.mark.parametrize(("command", "prog"), [(evaluate, "darenerf-eval"), (render, "darenerf-render"),
                                               (export, "darenerf-export")])
def test_the_only_checkpoint_damaged_says_there_is_no_other(run, cli, command, prog):
    with open(_ckpt(run, 2), "r+b") as fh:
        fh.truncate(1000)
    before = tree(run)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code, _, err = cli(command.entrypoint, prog, ["--run", run])
    assert not [w for w in caught if issubclass(w.category, RunWarning)], [str(w.message) for w in caught]
    assert_one_line_error(code, err, prog, f"{_ckpt(run, 2)}: cannot read checkpoint (damaged or not a torch.save "
                                           f"file); there is no other checkpoint in {run / 'checkpoints'} to fall "
                                           "back to")
    assert tree(run) == before


def test_every_checkpoint_damaged_warns_of_the_newer_and_names_the_oldest(run, cli):
    _ckpt(run, 2).write_bytes(b"\x00garbage")
    _ckpt(run, 1).write_bytes(b"\x00garbage too")
    with pytest.warns(RunWarning) as caught:
        code, _, err = cli(export.entrypoint, "darenerf-export", ["--run", run])
    assert [str(w.message) for w in caught if issubclass(w.category, RunWarning)] == [
        f"{_ckpt(run, 2)}: cannot read checkpoint (damaged or not a torch.save file); falling back to the previous "
        "checkpoint"]
    assert_one_line_error(code, err, "darenerf-export", f"{_ckpt(run, 1)}: cannot read checkpoint", "no readable "
                          f"checkpoint is left in {run / 'checkpoints'} (none of its 2 reads)")


def test_eval_json_records_a_newer_checkpoint_passed_over(run, cli):
    """The evaluation falls back to the newest readable checkpoint with a warning; eval.json says so too, not only
    the terminal (its step and checkpoint alone would not tell a newer one was there)."""
    data = _ckpt(run, 2).read_bytes()
    _ckpt(run, 3).write_bytes(data[:1000])  # a newer, truncated checkpoint
    with pytest.warns(RunWarning):
        code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", run])
    assert code == 0, err
    result = json.loads((run / "eval.json").read_text())
    assert result["steps"] == 2 and result["checkpoint"] == str(_ckpt(run, 2))
    assert result["checkpoint_warnings"] == [f"{_ckpt(run, 3)}: cannot read checkpoint (damaged or not a torch.save "
                                             "file); falling back to the previous checkpoint"]
