"""Checkpoints are checked against the run before anything is loaded (format, run config, parameter names, ranks);
messages name the checkpoint file and key; --resume skips an unreadable newest checkpoint, says so and sets it
aside; eval / render / export on a half-written run fail with one line."""

import shutil

import pytest
import torch

from darenerf_plugin.cli import evaluate, export, render
from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.errors import RunWarning

from .conftest import MICRO, assert_one_line_error, tree


def _train(cli, scene, out, *extra):
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", out, *MICRO,
                                                 "--checkpoint-every", "1", *extra])
    assert code == 0, err
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two finished runs of different settings on one scene (trained once per module)."""
    from darenerf_plugin.cli.train import main

    root = tmp_path_factory.mktemp("ckpt")
    scene = _scene(root / "scene")
    a, b = root / "a", root / "b"
    main(["tensorf", "--data", str(scene), "--output-dir", str(a), *MICRO, "--max-steps", "2",
          "--checkpoint-every", "1"])
    main(["tensorf", "--data", str(scene), "--output-dir", str(b), *MICRO, "--max-steps", "2",
          "--model.field.app-dim", "9"])
    return scene, a, b


def _scene(path):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("_fixtures", Path(__file__).parents[1] / "conftest.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_blender_scene(path)


@pytest.fixture
def run_a(runs, tmp_path):
    scene, a, _ = runs
    copy = tmp_path / "a"
    shutil.copytree(a, copy)
    return scene, copy


def _ckpt(run, step):
    return run / "checkpoints" / f"step-{step:09d}.pt"


def test_checkpoint_of_another_run_is_refused(runs, run_a, cli):
    scene, run = run_a
    shutil.copy(_ckpt(runs[2], 2), _ckpt(run, 2))
    before = tree(run)
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", run])
    assert_one_line_error(code, err, "darenerf-eval", f"{_ckpt(run, 2)} [config]: written by a different run",
                          "model.field.app_dim")
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", run, *MICRO,
                                                 "--checkpoint-every", "1", "--max-steps", "3", "--resume"])
    assert_one_line_error(code, err, "darenerf-train", f"{_ckpt(run, 2)} [config]: written by a different run")
    assert tree(run) == before


def test_checkpoint_missing_keys_or_of_another_format(run_a, cli):
    _, run = run_a
    data = torch.load(_ckpt(run, 2), weights_only=True)
    del data["trainer"]
    torch.save(data, _ckpt(run, 2))
    _ckpt(run, 1).unlink()
    code, _, err = cli(export.entrypoint, "darenerf-export", ["--run", run])
    assert_one_line_error(code, err, "darenerf-export", f"{_ckpt(run, 2)} [trainer]: missing")
    data["format"] = 99
    torch.save(data, _ckpt(run, 2))
    code, _, err = cli(render.entrypoint, "darenerf-render", ["--run", run])
    assert_one_line_error(code, err, "darenerf-render", "[format]: checkpoint format 99; this version reads format 1")
    assert not (run / "renders").exists() and not (run / "model.drnf").exists()


def test_parameter_that_does_not_fit_is_named(run_a, cli):
    _, run = run_a
    for step in (1, 2):
        data = torch.load(_ckpt(run, step), weights_only=True)
        data.pop("config")  # a checkpoint from before the run config was recorded: only shapes can tell
        key = next(k for k, v in data["model"].items() if v.dim() == 2)
        data["model"][key] = data["model"][key][None]
        torch.save(data, _ckpt(run, step))
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", run])
    assert_one_line_error(code, err, "darenerf-eval", f"{_ckpt(run, 2)} [model.{key}]", "does not fit the model's")


def test_resume_falls_back_from_a_corrupt_newest_checkpoint(run_a, cli):
    scene, run = run_a
    _ckpt(run, 2).write_bytes(b"\x00garbage, not a zip archive")
    with pytest.warns(RunWarning, match=r"step-000000002.pt: cannot read checkpoint \(damaged or not a torch.save "
                                        r"file\); moved aside to step-000000002.pt.corrupt"):
        code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", run, *MICRO,
                                                     "--checkpoint-every", "1", "--max-steps", "3", "--resume"])
    assert code == 0, err
    events = (run / "events.log").read_text()
    assert "resumed from step-000000001.pt" in events and "falling back to the previous checkpoint" in events
    assert (run / "checkpoints" / "step-000000002.pt.corrupt").read_bytes().startswith(b"\x00garbage")
    assert torch.load(_ckpt(run, 3), weights_only=True)["step"] == 3


def test_half_written_runs(run_a, tmp_path, cli):
    _, run = run_a
    shutil.rmtree(run / "checkpoints")
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", run])
    assert_one_line_error(code, err, "darenerf-eval", "no checkpoint to load")
    (run / "config.json").write_text((run / "config.json").read_text()[:100])
    code, _, err = cli(render.entrypoint, "darenerf-render", ["--run", run])
    assert_one_line_error(code, err, "darenerf-render", "config.json: not valid JSON")
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = cli(export.entrypoint, "darenerf-export", ["--run", empty])
    assert_one_line_error(code, err, "darenerf-export", "not a run folder (no config.json)")


def test_checkpoint_from_before_a_config_field_was_added_still_loads(run_a, cli):
    """A run recorded before a model field existed (here the occlusion loss settings, removed from its config.json
    and from the config inside its checkpoints) evaluates and resumes: the missing field takes its default, as
    config.json's reader gives it, and is not a difference. A field that really differs is still refused."""
    import json

    from darenerf_plugin.engine import checkpoint as ckpt

    scene, run = run_a

    def drop(cfg):
        for key in ("occlusion_weight", "occlusion_fraction"):
            del cfg["model"][key]
        return cfg

    cfg_path = run / "config.json"
    cfg_path.write_text(json.dumps(drop(json.loads(cfg_path.read_text()))))
    for path in ckpt.list_checkpoints(run):
        data = torch.load(path, map_location="cpu", weights_only=False)
        data["config"] = json.dumps(drop(json.loads(data["config"])))
        torch.save(data, path)
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", run])
    assert code == 0, err
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", run, *MICRO,
                                                 "--checkpoint-every", "1", "--max-steps", "3", "--resume"])
    assert code == 0, err
    # an added field set to something other than its default is a difference
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", run, *MICRO,
                                                 "--checkpoint-every", "1", "--max-steps", "4", "--resume",
                                                 "--model.occlusion-weight", "0.5"])
    assert_one_line_error(code, err, "darenerf-train", "holds a different run", "model.occlusion_weight")
    # a field that only evaluation and rendering read may change on resume: nothing the checkpoints hold depends on it
    code, _, err = cli(train, "darenerf-train", ["tensorf", "--data", scene, "--output-dir", run, *MICRO,
                                                 "--checkpoint-every", "1", "--max-steps", "4", "--resume",
                                                 "--model.render-early-stop", "off"])
    assert code == 0, err
