"""The native kernel build never hangs: a build SIGKILLed mid-way leaves torch's lock file behind, and the next
run removes it instead of sleeping forever; a build running elsewhere is waited for only up to a timeout."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from darenerf_plugin.kernels import native
from darenerf_plugin.utils.locks import FileLock


@pytest.fixture
def ext_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "ext"))
    monkeypatch.delenv("DARENERF_NATIVE", raising=False)
    native.load.cache_clear()
    yield tmp_path / "ext"
    native.load.cache_clear()


def test_stale_torch_lock_is_removed_and_the_build_announced(ext_dir, monkeypatch, capsys):
    from torch.utils import cpp_extension

    name, folder = native.build_folder()
    (folder / "lock").write_text("")  # what a SIGKILLed build leaves
    seen = {}

    def fake_build(**kwargs):
        seen["lock_left"] = (folder / "lock").exists()
        seen["name"] = kwargs["name"]
        return "module"

    monkeypatch.setattr(cpp_extension, "load_inline", fake_build)
    with pytest.warns(RuntimeWarning, match="removed a stale build lock left by a killed build"):
        assert native.load() == "module"
    assert seen == {"lock_left": False, "name": name}
    assert "darenerf: compiling the CPU kernel, once" in capsys.readouterr().err


def test_kernel_warnings_are_one_line_at_the_command_line(ext_dir, monkeypatch):
    from torch.utils import cpp_extension

    from darenerf_plugin.cli import common

    _, folder = native.build_folder()
    (folder / "lock").write_text("")
    monkeypatch.setattr(cpp_extension, "load_inline", lambda **kwargs: "module")
    with pytest.warns(RuntimeWarning) as caught:
        native.load()
    (w,) = caught
    text = common._format_warning(w.message, w.category, w.filename, w.lineno)
    assert text == f"warning: removed a stale build lock left by a killed build: {folder / 'lock'}\n"


def test_a_build_in_another_process_is_waited_for_only_up_to_the_timeout(ext_dir, monkeypatch):
    _, folder = native.build_folder()
    holder = subprocess.Popen([sys.executable, "-c", (
        "import fcntl, os, sys, time\n"
        f"fd = os.open({str(folder / 'darenerf-build.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
        "fcntl.flock(fd, fcntl.LOCK_EX); os.write(fd, f'{os.getpid()} host 0'.encode())\n"
        "print('held', flush=True); time.sleep(120)\n")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        monkeypatch.setenv("DARENERF_NATIVE_LOCK_TIMEOUT", "1")
        t0 = time.monotonic()
        with pytest.warns(RuntimeWarning, match=rf"another process \(pid {holder.pid} on host .*for over 1 s"):
            assert native.load() is None
        assert time.monotonic() - t0 < 10
    finally:
        holder.kill()
        holder.wait()
    lock = FileLock(folder / "darenerf-build.lock")
    lock.try_acquire()  # free again once its holder is gone (raises LockHeld otherwise)
    lock.release()


@pytest.mark.slow
def test_train_after_a_build_was_killed(static_scene, tmp_path):
    """Fault injection end to end: SIGKILL a trainer while torch's build lock is held, then train again."""
    from .conftest import MICRO

    slow_cxx = tmp_path / "slow-cxx"
    slow_cxx.write_text("#!/bin/sh\nsleep 600\n")
    slow_cxx.chmod(0o755)
    env = dict(os.environ, TORCH_EXTENSIONS_DIR=str(tmp_path / "ext"), CXX=str(slow_cxx))
    env.pop("DARENERF_NATIVE", None)
    exe = Path(sys.executable).parent / "darenerf-train"
    cmd = [str(exe), "tensorf", "--data", str(static_scene), *MICRO, "--max-steps", "1"]
    first = subprocess.Popen([*cmd, "--output-dir", str(tmp_path / "a")], env=env, start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    try:
        while not list((tmp_path / "ext").glob("*/lock")):
            assert first.poll() is None and time.time() < deadline
            time.sleep(0.1)
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    assert list((tmp_path / "ext").glob("*/lock")), "the killed build left no lock: nothing was tested"
    env["CXX"] = "false"  # the retried build fails fast: the run must fall back, not hang
    proc = subprocess.run([*cmd, "--output-dir", str(tmp_path / "b")], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "removed a stale build lock" in proc.stderr and "compiling the CPU kernel, once" in proc.stderr
    assert "using embedding_bag instead" in proc.stderr
    assert (tmp_path / "b" / "checkpoints" / "step-000000001.pt").is_file()
