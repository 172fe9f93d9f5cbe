"""Only the newest checkpoints keep the optimiser state (twice the model's size); an older one holds the model and
the run state, and a resume that falls back to it restarts Adam's moments and says so."""

import json
import subprocess
import sys
from pathlib import Path

import torch

from darenerf_plugin.engine import checkpoint as ckpt


def _payload(step: int) -> dict:
    w = torch.full((1 << 16,), float(step))
    return {"model": {"w": w}, "optimizer": {"state": {0: {"exp_avg": w.clone(), "exp_avg_sq": w.clone()}},
                                             "param_groups": []},
            "rng": {"torch": torch.zeros(4, dtype=torch.uint8), "data": torch.zeros(4, dtype=torch.uint8),
                    "jitter": torch.zeros(4, dtype=torch.uint8)},
            "trainer": {"train_seconds": 1.0, "reset_step": 0, "nonfinite_total": 0}}


def test_older_checkpoints_drop_the_optimizer_state(tmp_path):
    for step in range(1, 6):
        ckpt.save_checkpoint(tmp_path, step, _payload(step), keep=3, keep_optimizer=2)
    kept = ckpt.list_checkpoints(tmp_path)
    assert [ckpt.checkpoint_step(p) for p in kept] == [3, 4, 5]
    loaded = [ckpt.load_checkpoint(p) for p in kept]
    assert loaded[0]["optimizer"] is None
    for data, step in zip(loaded[1:], (4, 5)):
        assert torch.equal(data["optimizer"]["state"][0]["exp_avg"], torch.full((1 << 16,), float(step)))
    # the model and the run state survive the rewrite, and the file is about a third of the size
    assert torch.equal(loaded[0]["model"]["w"], torch.full((1 << 16,), 3.0))
    assert loaded[0]["trainer"]["train_seconds"] == 1.0
    assert kept[0].stat().st_size < 0.4 * kept[1].stat().st_size
    # without a limit (the default of the function) every kept checkpoint keeps its state
    other = tmp_path / "all"
    for step in range(1, 4):
        ckpt.save_checkpoint(other, step, _payload(step), keep=3)
    assert all(ckpt.load_checkpoint(p)["optimizer"] is not None for p in ckpt.list_checkpoints(other))


def test_resume_from_a_checkpoint_without_optimizer_state(dynamic_scene, tmp_path):
    out = tmp_path / "run"
    base = [str(Path(sys.executable).parent / "darenerf-train"), "hexplane", "--data", str(dynamic_scene),
            "--output-dir", str(out), "--threads", "1", "--datamanager.batch-size", "64",
            "--model.grid.init-voxels", "4096", "--model.grid.final-voxels", "8000", "--model.grid.time-init", "4",
            "--model.grid.time-final", "4", "--eval-images", "1", "--checkpoint-every", "2", "--keep-checkpoints",
            "3"]
    subprocess.run([*base, "--max-steps", "6"], check=True, capture_output=True, text=True, timeout=300)
    kept = ckpt.list_checkpoints(out)
    assert [ckpt.checkpoint_step(p) for p in kept] == [2, 4, 6]
    assert [ckpt.load_checkpoint(p)["optimizer"] is None for p in kept] == [True, True, False]
    kept[-1].unlink()
    kept[-2].unlink()  # only the oldest is left: the model at step 2, no moments
    done = subprocess.run([*base, "--max-steps", "8", "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    events = (out / "events.log").read_text()
    assert "step-000000002.pt holds no optimiser state" in events
    assert "resumed from step-000000002.pt" in events
    last = ckpt.load_checkpoint(ckpt.list_checkpoints(out)[-1])
    assert last["step"] == 8 and last["optimizer"] is not None
    # the moments restarted at step 2: Adam's step count is 6, not 8
    steps = {int(s["step"]) for s in last["optimizer"]["state"].values() if "step" in s}
    assert steps == {6}
    assert json.loads((out / "config.json").read_text())["keep_optimizer_states"] == 1
