"""A run's folder over its life: a fresh start that fails in its first step leaves nothing that refuses the
corrected command; --resume never trains backwards and keeps config.json to the session's settings; a run whose
dataset moved is evaluated from the new folder with --data, and without it the error says so."""

import json
import shutil

import pytest

from darenerf_plugin.cli import evaluate
from darenerf_plugin.cli.train import entrypoint as train
from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.launch import build_config

from .conftest import MICRO, assert_one_line_error, tree


def _config(scene, out, *extra):
    return build_config("tensorf", ["--data", str(scene), "--output-dir", str(out), *MICRO, *extra])


def test_a_start_that_fails_in_its_first_step_leaves_no_run(static_scene, tmp_path, monkeypatch):
    """Before, the folder kept config.json and the logs of a run that never trained, and the corrected command
    was refused ("already holds a run"). Files the start did not write stay, and so does their folder."""
    out = tmp_path / "run"

    def broken_step(self):
        raise RuntimeError("simulated failure in the first step")

    with monkeypatch.context() as m:
        m.setattr(Trainer, "train_step", broken_step)
        trainer = Trainer(_config(static_scene, out, "--max-steps", "2"), quiet=True)
        assert (out / "config.json").is_file() and (out / "events.log").is_file()
        with pytest.raises(RuntimeError, match="simulated failure"):
            trainer.train()
    assert not out.exists()
    # the same command now trains
    Trainer(_config(static_scene, out, "--max-steps", "2"), quiet=True).train()
    assert (out / "checkpoints" / "step-000000002.pt").is_file()

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("kept")
    with monkeypatch.context() as m:
        m.setattr(Trainer, "train_step", broken_step)
        with pytest.raises(RuntimeError):
            Trainer(_config(static_scene, mine, "--max-steps", "2"), quiet=True).train()
    assert tree(mine) == ["notes.txt"]


def test_a_process_lost_while_the_run_starts_leaves_no_run_and_one_line(static_scene, tmp_path, monkeypatch, cli):
    """Under torchrun a collective of the start-up (the run folder's path sent to the other ranks) fails when a
    process is killed; before, the command printed gloo's raw message and left a run folder that refused the same
    command. Simulated here by the failure the broadcast raises."""
    from darenerf_plugin.engine import distributed as ddp

    out = tmp_path / "run"
    opened = Trainer._open_run_dir

    def open_then_lose(self):
        opened(self)
        assert (out / "config.json").is_file()
        raise ddp.RankLost("[../third_party/gloo/gloo/transport/tcp/pair.cc:534] Connection closed by peer")

    monkeypatch.setattr(Trainer, "_open_run_dir", open_then_lose)
    argv = ["tensorf", "--data", static_scene, "--output-dir", out, *MICRO, "--max-steps", "2"]
    code, _, err = cli(train, "darenerf-train", argv)
    assert_one_line_error(code, err, "darenerf-train", "rank 0: another process of the run stopped before the "
                          "first step", "Connection closed by peer", "run the same torchrun command again", status=4)
    assert not out.exists()
    monkeypatch.setattr(Trainer, "_open_run_dir", opened)

    # torchrun's SIGTERM to the survivors lands anywhere in the start-up, here while the logs open
    from darenerf_plugin.engine.logging import RunLogger
    from darenerf_plugin.errors import Terminated

    def terminated(self, *args):
        raise Terminated()

    with monkeypatch.context() as m:
        m.setattr(RunLogger, "components", terminated)
        code, _, err = cli(train, "darenerf-train", argv)
    assert code == 143 and "darenerf-train: terminated" in err, err
    assert not out.exists()
    code, _, err = cli(train, "darenerf-train", argv)  # the same command
    assert code == 0, err


def test_resume_never_trains_backwards_and_records_the_sessions_settings(static_scene, tmp_path, cli):
    out = tmp_path / "run"
    Trainer(_config(static_scene, out, "--max-steps", "2"), quiet=True).train()
    before = {p: (out / p).read_bytes() for p in tree(out) if (out / p).is_file() and not p.endswith("train.lock")}
    argv = ["tensorf", "--data", static_scene, "--output-dir", out, *MICRO, "--resume"]
    code, _, err = cli(train, "darenerf-train", [*argv, "--max-steps", "1"])
    line = assert_one_line_error(code, err, "darenerf-train", "step-000000002.pt: the run is at step 2, past "
                                                              "--max-steps 1; nothing to train")
    assert "finished" not in line
    assert {p: (out / p).read_bytes() for p in before} == before  # not a byte changed
    code, _, err = cli(train, "darenerf-train", [*argv, "--max-steps", "3"])
    assert code == 0, err
    assert json.loads((out / "config.json").read_text())["max_steps"] == 3


def test_resume_of_a_finished_run_leaves_it_as_it_was(static_scene, tmp_path, cli):
    out = tmp_path / "run"
    Trainer(_config(static_scene, out, "--max-steps", "2"), quiet=True).train()
    ckpts = sorted((out / "checkpoints").iterdir())
    saved = {p: p.read_bytes() for p in ckpts}
    metrics = (out / "metrics.jsonl").read_text()
    argv = ["tensorf", "--data", static_scene, "--output-dir", out, *MICRO, "--resume", "--max-steps", "2"]
    code, stdout, err = cli(train, "darenerf-train", argv)
    assert code == 0, err
    assert "already finished its 2 steps" in stdout
    assert sorted((out / "checkpoints").iterdir()) == ckpts
    assert {p: p.read_bytes() for p in ckpts} == saved  # the checkpoint is not rewritten
    assert (out / "metrics.jsonl").read_text() == metrics  # no second final line
    assert "the run is finished, nothing to train" in (out / "events.log").read_text()

    # interrupted during its final evaluation (the checkpoint written, the final line not): the resume evaluates
    lines = metrics.splitlines(keepends=True)
    assert json.loads(lines[-1])["final"] == 1.0
    (out / "metrics.jsonl").write_text("".join(lines[:-1]) + '{"step": 2, "wall_sec')  # and a line cut short
    code, stdout, err = cli(train, "darenerf-train", argv)
    assert code == 0, err
    assert "finished 2 steps" in stdout
    assert {p: p.read_bytes() for p in ckpts} == saved
    last = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    assert last["step"] == 2 and last["final"] == 1.0 and last["test_psnr"] == json.loads(lines[-1])["test_psnr"]


def test_a_run_whose_dataset_moved_is_read_with_data(static_scene, tmp_path, cli):
    out = tmp_path / "run"
    Trainer(_config(static_scene, out, "--max-steps", "1"), quiet=True).train()
    moved = tmp_path / "moved"
    shutil.move(static_scene, moved)
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", out])
    assert_one_line_error(code, err, "darenerf-eval", f"{out / 'config.json'} [data]: the dataset the run was "
                                                      f"trained on, {static_scene}, is gone",
                          "pass its new folder with --data")
    assert not (out / "eval.json").exists()
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", out, "--data", moved])
    assert code == 0, err
    assert json.loads((out / "eval.json").read_text())["steps"] == 1
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", out, "--data", tmp_path / "nowhere"])
    assert_one_line_error(code, err, "darenerf-eval", "nowhere: --data: not a dataset folder")


def test_a_config_missing_what_identifies_the_run_names_it(static_scene, tmp_path, cli):
    """With its model section deleted, config.json used to take the default model and the checkpoint was blamed
    ("written by a different run")."""
    out = tmp_path / "run"
    Trainer(_config(static_scene, out, "--max-steps", "1"), quiet=True).train()
    cfg = json.loads((out / "config.json").read_text())
    del cfg["model"]
    (out / "config.json").write_text(json.dumps(cfg))
    code, _, err = cli(evaluate.entrypoint, "darenerf-eval", ["--run", out])
    assert_one_line_error(code, err, "darenerf-eval", f"{out / 'config.json'} [model]: missing: the run's config is "
                                                      "incomplete")
