"""Flags that can only produce garbage are refused before anything is read or written, naming the flag; a model
that turned non-finite is never saved over the last good checkpoint."""

import pytest
import torch

from darenerf_plugin.cli.train import build_config, entrypoint
from darenerf_plugin.configs.checks import config_problems
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.errors import TrainingDiverged

from .conftest import MICRO, assert_one_line_error, tree

BAD_FLAGS = [
    (["--optim.lr-grid", "nan"], "--optim.lr-grid must be a finite number, got nan"),
    (["--optim.lr-net", "inf"], "--optim.lr-net must be a finite number, got inf"),
    (["--optim.lr-grid", "-0.1"], "--optim.lr-grid must be >= 0.0, got -0.1"),
    (["--model.field.tv-spatial", "nan"], "--model.field.tv-spatial must be a finite number"),
    (["--model.field.l1-density", "-1"], "--model.field.l1-density must be >= 0.0"),
    (["--optim.betas", "0.9", "1.5"], "--optim.betas must both be in [0, 1)"),
    (["--optim.eps", "0"], "--optim.eps must be > 0"),
    (["--eval-chunk", "0"], "--eval-chunk must be -1 (automatic) or a ray count >= 1, got 0"),
    (["--log-every", "0"], "--log-every must be >= 1, got 0"),
    (["--keep-checkpoints", "0"], "--keep-checkpoints must be >= 1"),
    (["--max-steps", "0"], "--max-steps must be >= 1"),
    (["--train-chunk", "-5"], "--train-chunk must be -1 (automatic)"),
    # values that used to fail in the first step with a traceback, or train a model that cannot learn
    (["--model.step-ratio", "0"], "--model.step-ratio must be > 0"),
    (["--model.max-samples", "0"], "--model.max-samples must be >= 1, got 0"),
    (["--model.distance-scale", "0"], "--model.distance-scale must be > 0"),
    (["--model.weight-threshold", "2"], "--model.weight-threshold must be in [0, 1), got 2.0"),
    (["--model.field.density-components", "0", "0", "0"], "--model.field.density-components must be >= 1 per pair"),
    (["--model.field.app-dim", "0"], "--model.field.app-dim must be >= 1, got 0"),
    (["--model.field.mlp.hidden", "0"], "--model.field.mlp.hidden must be >= 1, got 0"),
    (["--model.grid.time-init", "0"], "--model.grid.time-init must be >= 1, got 0"),
    (["--viewer-port", "99999"], "--viewer-port must be a TCP port in 1..65535, got 99999"),
    # schedules that would shrink the grid or give a step another step's size
    (["--model.grid.final-voxels", "100"], "--model.grid.final-voxels must be >= init_voxels (4096; the schedule only "
                                           "upsamples), got 100"),
    (["--model.grid.upsample-steps", "5", "3"], "--model.grid.upsample-steps must be increasing steps, got 5 3"),
    (["--model.grid.upsample-steps", "3", "3"], "--model.grid.upsample-steps must be increasing steps, got 3 3"),
    # a plane type's own check (a tyro box before it was one)
    (["model.field.planes:dare", "--model.field.planes.levels", "7"], "--model.field.planes.levels must be in 1..6, "
                                                                      "got 7"),
]


@pytest.mark.parametrize("flags,needle", BAD_FLAGS, ids=[" ".join(f) for f, _ in BAD_FLAGS])
def test_bad_flag_is_refused_at_start(flags, needle, static_scene, tmp_path, cli):
    out = tmp_path / "run"
    before = tree(static_scene)
    code, _, err = cli(entrypoint, "darenerf-train",
                       ["tensorf", "--data", static_scene, "--output-dir", out, *MICRO, *flags])
    assert_one_line_error(code, err, "darenerf-train", needle)
    assert not out.exists() and tree(static_scene) == before


def test_nested_and_plugin_configs_are_walked():
    """The finite rule reaches every nested config (plugins included) without per-field code."""
    cfg = TrainConfig()
    cfg.datamanager.train_fraction = float("nan")
    cfg.optim.betas = (0.9, float("inf"))
    found = list(config_problems(cfg))
    assert "--datamanager.train-fraction must be a finite number, got nan" in found
    assert "--optim.betas must be a finite number, got inf" in found


def test_non_finite_model_is_never_saved(static_scene, tmp_path):
    cfg = build_config("tensorf", ["--data", str(static_scene), "--output-dir", str(tmp_path / "run"), *MICRO,
                                   "--max-steps", "1"])
    trainer = Trainer(cfg, quiet=True)
    trainer.train()
    ckpts = sorted((tmp_path / "run" / "checkpoints").iterdir())
    assert [p.name for p in ckpts] == ["step-000000001.pt"]
    good = ckpts[0].read_bytes()
    with torch.no_grad():
        next(trainer.model.parameters()).view(-1)[0] = float("inf")
    trainer.step = 2
    with pytest.raises(TrainingDiverged, match="non-finite values at step 2, not saved; last good checkpoint: "
                                               "step-000000001.pt"):
        trainer.save()
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == ["step-000000001.pt"]
    assert ckpts[0].read_bytes() == good


@pytest.mark.parametrize("chunk", [0, -2])
def test_render_chunk_flags_of_eval_render_and_report(chunk, tmp_path):
    from darenerf_plugin.cli import evaluate, render, report
    from darenerf_plugin.errors import ConfigError

    msg = f"must be -1 .automatic. or a ray count >= 1, got {chunk}"
    with pytest.raises(ConfigError, match=f"--chunk {msg}"):
        evaluate.main(evaluate.EvalArgs(run=tmp_path, chunk=chunk))
    with pytest.raises(ConfigError, match=f"--chunk {msg}"):
        render.main(render.RenderArgs(run=tmp_path, chunk=chunk))
    with pytest.raises(ConfigError, match=f"--eval-chunk {msg}"):
        report.main(["--data", str(tmp_path), "--output", str(tmp_path / "r"), "--eval-chunk", str(chunk)])


@pytest.mark.parametrize("flags,needle", [
    (["--port", "99999"], "--port must be a TCP port in 1..65535, got 99999"),
    (["--port", "-1"], "--port must be a TCP port in 1..65535, got -1"),
    (["--preview-seconds", "nan"], "--preview-seconds must be a finite number, got nan"),
    (["--max-resolution", "8"], "--max-resolution must be >= 16, got 8"),
])
def test_viewer_flags_are_refused_before_its_server_starts(flags, needle, tmp_path, cli):
    """A port the server cannot bind failed in viser's thread (a traceback) and left the command waiting forever."""
    from darenerf_plugin.cli import view

    code, _, err = cli(view.entrypoint, "darenerf-view", ["--run", tmp_path, *flags])
    assert_one_line_error(code, err, "darenerf-view", needle)


@pytest.mark.parametrize("flags,needle", [
    (["--lowpass-bits", "0"], "--lowpass-bits must be in 1..16, got 0"),
    (["--bits", "33"], "--bits must be in 1..16, got 33"),
])
def test_export_bit_depths_are_named_by_their_flag(flags, needle, tmp_path, cli):
    from darenerf_plugin.cli import export

    code, _, err = cli(export.entrypoint, "darenerf-export", ["--run", tmp_path, *flags])
    assert_one_line_error(code, err, "darenerf-export", needle)
