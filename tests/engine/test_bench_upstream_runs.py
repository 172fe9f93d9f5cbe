"""benchmarks/upstream_runs.py, the harness that runs the official TensoRF / HexPlane codes beside ours: their
commands size the images as the scene's own, the torchvision stand-in converts images as ToTensor does, the
HexPlane launcher makes dataclass-instance defaults valid on Python >= 3.11, and rays/s come from the difference of
two processes' wall clocks."""

import argparse
import subprocess
import sys
import textwrap

import numpy as np
import pytest


def test_their_commands_train_at_the_scenes_own_image_size(load_benchmark, static_scene, tmp_path):
    up = load_benchmark("upstream_runs")
    # the fixture's images are 16 px wide; both codes size Blender images as 800 / downsample
    cmd = up.command("tensorf", tmp_path, static_scene, 4096, 261, tmp_path / "out", "py")
    assert cmd[cmd.index("--downsample_train") + 1] == "50.0" and cmd[cmd.index("--n_iters") + 1] == "261"
    assert cmd[cmd.index("--batch_size") + 1] == "4096" and cmd[cmd.index("--datadir") + 1] == str(static_scene)
    hp = up.command("hexplane", tmp_path, static_scene, 1024, 294, tmp_path / "out", "py", tmp_path / "launch.py")
    assert hp[:3] == ["py", str(tmp_path / "launch.py"), "main.py"]
    assert "data.downsample=50.0" in hp and "optim.n_iters=294" in hp and "optim.batch_size=1024" in hp


def test_a_missing_checkout_is_named(load_benchmark, tmp_path):
    up = load_benchmark("upstream_runs")
    with pytest.raises(SystemExit, match="no HexPlane checkout"):
        up.checkout(tmp_path, "hexplane")


def test_the_torchvision_standin_converts_as_totensor(load_benchmark, tmp_path):
    up = load_benchmark("upstream_runs")
    probe = subprocess.run([sys.executable, "-c", "import torchvision.transforms"], capture_output=True)
    env, standin = up._env(sys.executable, 1, tmp_path)
    assert standin == (probe.returncode != 0)
    if not standin:
        pytest.skip("torchvision imports here: the stand-in is not used")
    code = textwrap.dedent("""
        import numpy as np, torch
        from torchvision import transforms as T
        img = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4) * 10
        t = T.Compose([T.ToTensor()])(img)
        print(tuple(t.shape), t.dtype, float(t[3, 1, 2]), float(t[0, 0, 1]))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    # HWC uint8 -> CHW float in [0, 1]: element (h=1, w=2, c=3) is (1*12 + 2*4 + 3) * 10 / 255
    words = out.stdout.split()
    assert words[:4] == ["(4,", "2,", "3)", "torch.float32"]
    expected = [np.float32(230) / np.float32(255), np.float32(40) / np.float32(255)]
    assert [float(w) for w in words[4:]] == [float(v) for v in expected]


def test_the_hexplane_launcher_runs_dataclass_instance_defaults(load_benchmark, tmp_path):
    up = load_benchmark("upstream_runs")
    code = tmp_path / "code"
    code.mkdir()
    # HexPlane's config/config.py pattern: a dataclass whose field default is another dataclass's instance
    (code / "main.py").write_text(textwrap.dedent("""
        from dataclasses import dataclass

        @dataclass
        class Optim:
            lr: float = 0.02

        @dataclass
        class Config:
            optim: Optim = Optim()

        a, b = Config(), Config()
        a.optim.lr = 1.0
        print(b.optim.lr, Config().optim.lr)
    """))
    launcher = tmp_path / "launch.py"
    launcher.write_text(up._HEXPLANE_LAUNCHER)
    plain = subprocess.run([sys.executable, "main.py"], cwd=code, capture_output=True, text=True)
    if sys.version_info >= (3, 11):
        assert plain.returncode != 0 and "mutable default" in plain.stderr
    run = subprocess.run([sys.executable, str(launcher), "main.py"], cwd=code, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    # each instance gets its own copy of the default: editing one leaves the next untouched
    assert run.stdout.split() == ["0.02", "0.02"]


def test_side_by_side_rates_come_from_the_difference_of_two_runs(load_benchmark, monkeypatch):
    bench = load_benchmark("bench_upstream_training")
    order = []
    ours = {1: [30.0], 50: [40.0], 250: [130.0, 150.0]}  # process seconds per iteration count (1: the warm-up)
    theirs = {50: [100.0], 250: [850.0, 950.0]}

    class Theirs:
        standin = True

        def seconds(self, method, data, batch, iters):
            order.append(("theirs", iters))
            return theirs[iters].pop(0)

        def commit(self, method):
            return "abc"

    def ours_timed(method, batch, steps, *a):
        order.append(("ours", steps))
        return ours[steps].pop(0)

    monkeypatch.setattr(bench, "ours_timed", ours_timed)
    args = argparse.Namespace(threads=2, device="cpu", long_runs=2)
    r = bench.side_by_side("tensorf", 4096, 50, 250, args, None, Theirs())
    # the long runs in mirrored order, so that a drifting machine speed hits both sides alike
    assert order == [("ours", 1), ("ours", 50), ("theirs", 50), ("ours", 250), ("theirs", 250), ("theirs", 250),
                     ("ours", 250)]
    assert r["rays_per_s"] == pytest.approx(4096 * 200 / (140.0 - 40.0))
    assert r["upstream_rays_per_s"] == pytest.approx(4096 * 200 / (900.0 - 100.0))
    assert r["speedup"] == pytest.approx(8.0) and r["timed_steps"] == 200
    assert r["upstream"] == "measured in this command" and r["upstream_commit"] == "abc"
