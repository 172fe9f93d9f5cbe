"""One trainer per run folder (fault injection: a live trainer, then the same trainer SIGKILLed), and output folders
that cannot hold a run (a file in the way, a write that fails for lack of space) fail with one line, exit 2."""

import errno
import fcntl
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.utils.locks import FileLock, LockHeld

from .conftest import MICRO, assert_one_line_error, tree

EXE = Path(sys.executable).parent / "darenerf-train"


def _cmd(scene, out, *extra):
    return [str(EXE), "tensorf", "--data", str(scene), "--output-dir", str(out), *MICRO, "--checkpoint-every", "1",
            *extra]


def _wait_for_checkpoint(proc, run, timeout=300):
    deadline = time.time() + timeout
    while not (run / "checkpoints").is_dir() or not any((run / "checkpoints").glob("step-*.pt")):
        assert proc.poll() is None, proc.stderr.read()
        assert time.time() < deadline, "the trainer wrote no checkpoint"
        time.sleep(0.1)


def test_second_trainer_is_refused_and_a_killed_ones_lock_is_taken_over(static_scene, tmp_path, cli):
    run = tmp_path / "run"
    first = subprocess.Popen(_cmd(static_scene, run, "--max-steps", "100000"), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, text=True)
    try:
        _wait_for_checkpoint(first, run)
        code, _, err = cli(train, "darenerf-train", _cmd(static_scene, run, "--max-steps", "100000", "--resume")[1:])
        assert_one_line_error(code, err, "darenerf-train", f"{run} is in use by another trainer (pid {first.pid} on ")
        first.send_signal(signal.SIGKILL)
        first.wait(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
    # the kernel dropped the dead trainer's lock: --resume continues without any manual clean-up
    assert str(first.pid) in (run / "train.lock").read_text()
    done = max(int(p.name[5:14]) for p in (run / "checkpoints").glob("step-*.pt"))
    code, _, err = cli(train, "darenerf-train", _cmd(static_scene, run, "--max-steps", str(done + 1), "--resume")[1:])
    assert code == 0, err
    assert (run / "checkpoints" / f"step-{done + 1:09d}.pt").is_file()
    assert (run / "train.lock").read_text() == ""  # released at the end


def test_exclusive_file_fallback_detects_dead_holders(tmp_path, monkeypatch):
    """Where flock is unsupported, the PID in the lock file decides: a dead holder's lock is taken over."""

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_flock)
    path = tmp_path / "train.lock"
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / "train.lock.pid").write_text(f"{sleeper.pid} {os.uname().nodename} {time.time():.0f}\n")
        with pytest.raises(LockHeld, match=f"pid {sleeper.pid} on"):
            FileLock(path).try_acquire()
    finally:
        sleeper.kill()
        sleeper.wait()
    lock = FileLock(path)
    lock.try_acquire()  # the holder is dead now
    assert (tmp_path / "train.lock.pid").read_text().split()[0] == str(os.getpid())
    with pytest.raises(LockHeld):
        FileLock(path).try_acquire()
    lock.release()
    assert not (tmp_path / "train.lock.pid").exists()


def test_output_folder_that_is_a_file(static_scene, tmp_path, cli):
    out = tmp_path / "out"
    out.write_text("not a folder")
    code, _, err = cli(train, "darenerf-train", _cmd(static_scene, out, "--max-steps", "1")[1:])
    assert_one_line_error(code, err, "darenerf-train", f"{out}: is a file, not a folder")
    code, _, err = cli(train, "darenerf-train", _cmd(static_scene, out / "run", "--max-steps", "1")[1:])
    assert_one_line_error(code, err, "darenerf-train", "cannot use it as the run folder (Not a directory)")
    assert out.read_text() == "not a folder"


def _limit_file_size():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit then fail with EFBIG, as on a full disk
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, 64 * 1024))


def test_write_that_fails_for_lack_of_space(static_scene, tmp_path):
    """A checkpoint larger than the space left: one line naming it, exit 2, no temporary file left behind."""
    run = tmp_path / "run"
    proc = subprocess.run(_cmd(static_scene, run, "--max-steps", "2"), capture_output=True, text=True, timeout=600,
                          preexec_fn=_limit_file_size)
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("darenerf-train: error: ") and "Traceback" not in proc.stderr
    assert "step-000000001.pt: cannot write (File too large); its previous content is unchanged" in last
    assert [p for p in tree(run) if p.endswith(".tmp")] == []
    assert (run / "config.json").is_file()
