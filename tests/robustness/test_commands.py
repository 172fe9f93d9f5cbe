"""Dataparser flags apply when the scene is first inspected; a failed parse leaves no cache behind; report
--render-only refuses a corrupt or foreign report.json; SIGINT / SIGTERM end every command cleanly (130 / 143, one
line, no traceback) wherever they arrive, and what was saved stays intact."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import darenerf_plugin.data.video_cache as vc
from darenerf_plugin.cli import report
from darenerf_plugin.cli.train import build_config, entrypoint as train
from darenerf_plugin.errors import DataError

from .conftest import MICRO, assert_one_line_error, tree

W, H, T = 32, 24, 6


def _video_scene(root: Path, names=("cam00", "cam01", "cam02")) -> Path:
    import imageio.v3 as iio

    root.mkdir(parents=True)
    rows = []
    yy, xx = np.mgrid[0:H, 0:W]
    for k, name in enumerate(names):
        frames = np.array([np.stack([(xx * 8 + t * 10 + k * 40) % 256, (yy * 10) % 256, np.full_like(xx, 60)], -1)
                           for t in range(T)], np.uint8)
        iio.imwrite(root / f"{name}.mp4", frames, plugin="pyav", codec="libx264", fps=30)
        c2w = np.concatenate([np.eye(3), np.array([[0.2 * k - 0.3], [0.0], [0.05 * k]])], axis=1)
        mat = np.stack([-c2w[:, 1], c2w[:, 0], c2w[:, 2], c2w[:, 3], np.array([H, W, 30.0])], axis=1)
        rows.append(np.concatenate([mat.reshape(-1), [2.0 + k / 10, 8.0]]))
    np.save(root / "poses_bounds.npy", np.array(rows))
    return root


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return _video_scene(tmp_path_factory.mktemp("video") / "scene")


def test_dataparser_flags_apply_when_the_scene_is_first_inspected(video, tmp_path, cli):
    import shutil

    scene = Path(shutil.copytree(video, tmp_path / "scene"))
    (scene / "cam02.mp4").write_bytes(b"a broken stream")
    args = ["hexplane", "--data", scene, "--output-dir", tmp_path / "o",
            "--dataparser.cache-root", tmp_path / "cache"]
    code, _, err = cli(train, "darenerf-train", args)
    assert_one_line_error(code, err, "darenerf-train", "cam02.mp4 [video]: not a readable video")
    cfg = build_config("hexplane", [str(a) for a in args[1:]] + ["--dataparser.drop-cameras", "cam02"])
    assert cfg.dataparser.drop_cameras == ("cam02",)


def test_unwritable_cache_and_failed_parses_leave_no_cache(video, tmp_path, cli, monkeypatch):
    blocker = tmp_path / "cache_is_a_file"
    blocker.write_text("")
    code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", video, "--output-dir", tmp_path / "o",
                                                 "--dataparser.cache-root", blocker])
    assert_one_line_error(code, err, "darenerf-train", "[cache_root]: cannot write (Not a directory)",
                          "set --dataparser.cache-root to a writable folder")
    assert not (tmp_path / "o").exists()

    real = vc.decode_frames

    def fails_midway(path, start, count):  # fault injection: the stream breaks after two frames
        for k, frame in enumerate(real(path, start, count)):
            if k == 2:
                raise DataError(path, f"frame {k}", "cannot decode (injected)")
            yield frame

    monkeypatch.setattr(vc, "decode_frames", fails_midway)
    cache = tmp_path / "cache"
    code, _, err = cli(train, "darenerf-train", ["hexplane", "--data", video, "--output-dir", tmp_path / "o",
                                                 "--dataparser.cache-root", cache])
    assert_one_line_error(code, err, "darenerf-train", "cam01.mp4 [frame 2]: cannot decode (injected)")
    assert [p for p in tree(cache) if p.endswith((".npy", ".tmp", ".json"))] == []


@pytest.mark.parametrize("content,needle", [
    ("{\"format\": \"darenerf-report/1\", \"variants\": [", "report.json: not valid JSON"),
    ("[1, 2, 3]", "report.json: top level must be a JSON object"),
    ("{\"format\": \"someone-else/2\", \"variants\": []}", "report.json [format]: not a darenerf report"),
    ("{\"format\": \"darenerf-report/1\", \"variants\": [{}]}", "report.json: malformed report (missing key"),
])
def test_report_render_only_refuses_a_bad_report(content, needle, tmp_path, cli):
    (tmp_path / "report.json").write_text(content)
    (tmp_path / "report.md").write_text("kept")
    code, _, err = cli(report.entrypoint, "darenerf-report", ["--output", tmp_path, "--render-only"])
    assert_one_line_error(code, err, "darenerf-report", needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json", "report.md"]
    assert (tmp_path / "report.md").read_text() == "kept"


EXE = Path(sys.executable).parent


def _signal_after(cmd, delay, sig, timeout=120):
    # a shell's background jobs inherit SIGINT ignored: give the command the default, as a terminal does
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay)
    sent = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err, time.monotonic() - sent


@pytest.mark.parametrize("sig,code,word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_signal_early_in_a_training_command(sig, code, word, static_scene, tmp_path):
    """One second in, the command is importing, loading the scene or training (depending on the machine's load):
    each ends with one line and the signal's status; a run folder it started holds only complete files."""
    run = tmp_path / "run"
    rc, err, took = _signal_after([str(EXE / "darenerf-train"), "tensorf", "--data", str(static_scene),
                                   "--output-dir", str(run), *MICRO, "--max-steps", "100000"], 1.0, sig)
    last = err.strip().splitlines()[-1]
    assert rc == code and "Traceback" not in err, err
    assert last in (f"darenerf-train: {word}",) or last.startswith(f"darenerf-train: stopped by {sig.name}"), err
    assert took < 60
    assert [p for p in tree(run) if p.endswith(".tmp")] == []


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from darenerf_plugin.cli.train import main

    root = tmp_path_factory.mktemp("signals")
    spec = __import__("importlib.util").util.spec_from_file_location("_fx", Path(__file__).parents[1] / "conftest.py")
    mod = __import__("importlib.util").util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    scene = mod.write_blender_scene(root / "scene")
    main(["tensorf", "--data", str(scene), "--output-dir", str(root / "run"), *MICRO, "--max-steps", "1"])
    return root / "run"


@pytest.mark.parametrize("delay", [1.0, 4.0, 8.0])
def test_sigterm_anywhere_in_eval_and_render(trained, delay, tmp_path):
    """Wherever the signal lands (imports, loading the run, rendering, scoring, writing), the command ends with
    143 and one line, and every file it left is complete."""
    for cmd, out in ((["darenerf-eval", "--output", tmp_path / "eval.json"], tmp_path / "eval.json"),
                     (["darenerf-render", "--output", tmp_path / "renders"], tmp_path / "renders")):
        rc, err, took = _signal_after([str(EXE / cmd[0]), "--run", str(trained), *map(str, cmd[1:])], delay,
                                      signal.SIGTERM)
        assert took < 60 and "Traceback" not in err, err
        assert rc == 0 or (rc == 143 and err.strip().splitlines()[-1] == f"{cmd[0]}: terminated"), err
        if out.suffix == ".json" and out.exists():
            assert json.loads(out.read_text())["steps"] == 1
        for p in out.rglob("*") if out.is_dir() else []:
            assert not p.name.startswith(".") and not p.name.endswith(".tmp"), p
    assert sorted(p.name for p in (trained / "checkpoints").iterdir()) == ["step-000000001.pt"]
