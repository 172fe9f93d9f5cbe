"""No run is lost: SIGKILL at random moments and --resume ends bit-identical to an uninterrupted run; SIGINT and
SIGTERM save a checkpoint first; non-finite steps are skipped, counted, and too many in a row stop the run."""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ARGS = ["--max-steps", "14", "--checkpoint-every", "1", "--keep-checkpoints", "2", "--threads", "1",
        "--datamanager.batch-size", "64", "--model.grid.init-voxels", "4096", "--model.grid.final-voxels", "13824",
        "--model.grid.upsample-steps", "5", "9", "--model.occupancy.update-steps", "4", "8",
        "--model.grid.time-init", "4", "--model.grid.time-final", "6", "--eval-images", "1", "--log-every", "1"]


def train_cmd(scene, out, method="darenerf-s", extra=(), nan_steps=()):
    exe = [str(Path(sys.executable).parent / "darenerf-train")]
    if nan_steps:  # the NaN-loss test hook is not a flag: a wrapper sets it
        exe = [sys.executable, str(Path(__file__).with_name("nonfinite_train.py")), *map(str, nan_steps), "--"]
    return [*exe, method, "--data", str(scene), "--output-dir", str(out), *ARGS, *extra]


def _logged_step(run: Path) -> int:
    try:
        lines = (run / "metrics.jsonl").read_text().splitlines()
        return max((json.loads(x)["step"] for x in lines if x.strip()), default=0)
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def final_state(run: Path) -> dict:
    ckpts = sorted((run / "checkpoints").glob("step-*.pt"))
    data = torch.load(ckpts[-1], weights_only=True)
    return data


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_is_bit_identical(dynamic_scene, tmp_path):
    ref = tmp_path / "uninterrupted"
    subprocess.run(train_cmd(dynamic_scene, ref), check=True, capture_output=True, timeout=600)
    run = tmp_path / "killed"
    rng = random.Random(1234)
    kills, done = 0, 0
    for attempt in range(20):
        cmd = train_cmd(dynamic_scene, run, extra=["--resume"] if (run / "config.json").exists() else [])
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # kill at a random moment after a random number of further steps (possibly mid-checkpoint write)
        target = min(done + rng.randint(1, 4), 13) if kills < 4 else None
        while proc.poll() is None and target is not None and _logged_step(run) < target:
            time.sleep(0.02)
        if proc.poll() is None and target is not None:
            time.sleep(rng.uniform(0.0, 0.25))
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills += 1
            done = _logged_step(run)
            continue
        proc.wait(timeout=600)
        assert proc.returncode == 0, proc.stderr.read().decode()
        break
    else:
        pytest.fail("the killed run never finished")
    assert kills >= 3, f"only {kills} kills happened"
    a, b = final_state(ref), final_state(run)
    assert a["step"] == b["step"] == 14
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), f"{k} differs after {kills} kills"
    # no torn files were ever picked up, and only the newest K checkpoints remain
    assert len(list((run / "checkpoints").glob("step-*.pt"))) == 2


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_saves_a_checkpoint_before_exiting(dynamic_scene, tmp_path, sig):
    run = tmp_path / "run"
    cmd = train_cmd(dynamic_scene, run, method="hexplane")
    cmd[cmd.index("14")] = "100000"  # long enough to be interrupted
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not list((run / "checkpoints").glob("step-*.pt")) if (run / "checkpoints").exists() else True:
        assert time.time() < deadline and proc.poll() is None
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err
    assert f"stopped by {signal.Signals(sig).name}" in err and "Traceback" not in err
    saved = final_state(run)
    last_logged = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()][-1]
    assert saved["step"] >= last_logged  # the checkpoint holds every step that ran


def test_nonfinite_steps_are_skipped_and_too_many_stop_the_run(dynamic_scene, tmp_path):
    run = tmp_path / "skips"
    cmd = train_cmd(dynamic_scene, run, method="hexplane", nan_steps=(3, 6))
    cmd[cmd.index("14")] = "8"
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    events = (run / "events.log").read_text()
    assert events.count("non-finite loss or gradient: step skipped") == 2
    assert "2 in total" in events
    stepped = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines() if "loss" in x]
    assert 4 not in stepped and 7 not in stepped  # steps 3 and 6 (0-based) logged nothing

    run = tmp_path / "diverges"
    cmd = train_cmd(dynamic_scene, run, method="hexplane", nan_steps=(4, 5, 6),
                    extra=["--max-nonfinite-steps", "3", "--checkpoint-every", "2"])
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 3, proc.stderr
    assert "training diverged: 3 consecutive non-finite steps" in proc.stderr
    assert "last good checkpoint: step-000000004.pt" in proc.stderr and "Traceback" not in proc.stderr
    assert final_state(run)["step"] == 4
