"""Batches drawn ahead on a worker thread (``--datamanager.prefetch on``) train exactly the run that draws each batch
when its step starts: same parameters bit for bit, evaluations and checkpoints in between, and a resume from a
checkpoint written while a batch was drawn ahead."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from darenerf_plugin.data.prefetch import BatchPrefetcher
from darenerf_plugin.engine import distributed as ddp
from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.launch import build_config
from darenerf_plugin.models.radiance import RadianceModelConfig

STEPS = 8


def config(scene, out, prefetch: str, **kw):
    cfg = build_config("darenerf", ["--data", str(scene), "--output-dir", str(out), "--threads", "1",
                                    "--datamanager.prefetch", prefetch])
    cfg.max_steps, cfg.datamanager.batch_size, cfg.eval_images, cfg.log_every = STEPS, 64, 1, 1
    cfg.eval_every, cfg.checkpoint_every, cfg.keep_checkpoints, cfg.keep_optimizer_states = 3, 2, 10, 10
    assert isinstance(cfg.model, RadianceModelConfig)
    cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=16**3, final_voxels=24**3,
                                         upsample_steps=(3,), time_init=4, time_final=6)
    cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=(5,), num_times=2)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def model_at(run, step: int) -> dict[str, torch.Tensor]:
    return torch.load(run / "checkpoints" / f"step-{step:09d}.pt", weights_only=True)["model"]


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_prefetched_run_equals_the_synchronous_one_and_resumes_identically(dynamic_scene, tmp_path):
    trainer = Trainer(config(dynamic_scene, tmp_path / "sync", "off"), quiet=True)
    assert trainer.prefetcher is None  # off, and auto on CPU
    sync = trainer.train()
    trainer = Trainer(config(dynamic_scene, tmp_path / "ahead", "on"), quiet=True)
    assert trainer.prefetcher is not None
    ahead = trainer.train()
    assert "batch prefetch" in (ahead / "components.json").read_text()
    # checkpoints at 2, 4, 6 (each written with the next batch drawn ahead), evaluations at 3 and 6, upsampling at 3
    for step in (2, 4, 6, STEPS):
        assert_same(model_at(sync, step), model_at(ahead, step))
    # resume from step 4 (drop the later checkpoints): the batch drawn ahead for step 5 is drawn again
    for step in (6, STEPS):
        (ahead / "checkpoints" / f"step-{step:09d}.pt").unlink()
    Trainer(config(dynamic_scene, ahead, "on", resume=True), quiet=True).train()
    assert_same(model_at(sync, STEPS), model_at(ahead, STEPS))
    # and the check can fail: another seed trains another model
    other = model_at(Trainer(config(dynamic_scene, tmp_path / "other", "on", seed=7), quiet=True).train(), STEPS)
    assert any(not torch.equal(other[k], v) for k, v in model_at(sync, STEPS).items())


def test_per_step_reseeding_and_rewind(dynamic_scene, tmp_path):
    dm = Trainer(config(dynamic_scene, tmp_path / "run", "on"), quiet=True).datamanager

    def reseed(step: int) -> None:  # as under torchrun: rank 1's data stream of each step
        dm.generator.manual_seed(ddp.stream_seed(0, ddp.DATA_STREAM, 1, step))

    expected = []
    for step in range(4):
        reseed(step)
        expected.append(dm.next_batch(step, 32))
    pre = BatchPrefetcher(dm, 32, last_step=4, reseed=reseed)
    try:
        got = [pre.get(step) for step in range(4)]
        assert pre._pending is None  # nothing drawn ahead for the last step
    finally:
        pre.close()
    for e, g in zip(expected, got):
        assert torch.equal(e.origins, g.origins) and torch.equal(e.dirs, g.dirs) and torch.equal(e.rgb, g.rgb)
        assert torch.equal(e.times, g.times)

    # one sequential stream: rewind leaves the generator where drawing step 0 alone leaves it
    dm.seed(5)
    first = dm.next_batch(0, 32)
    after_first = dm.generator.get_state()
    dm.seed(5)
    pre = BatchPrefetcher(dm, 32, last_step=10)
    try:
        assert torch.equal(pre.get(0).rgb, first.rgb)
        assert pre._pending is not None and pre._pending[0] == 1
        pre.rewind()
        assert torch.equal(dm.generator.get_state(), after_first)
        second = pre.get(1)  # drawn again, now synchronously, from the rewound stream
    finally:
        pre.close()
    dm.seed(5)
    dm.next_batch(0, 32)
    assert torch.equal(dm.next_batch(1, 32).rgb, second.rgb)


def test_a_failing_draw_raises_on_the_training_thread_once(dynamic_scene, tmp_path):
    dm = Trainer(config(dynamic_scene, tmp_path / "run", "on"), quiet=True).datamanager
    pre = BatchPrefetcher(dm, 16, last_step=10)
    draw = dm.draw
    calls = []

    def failing(step, n=None):
        calls.append(step)
        if step == 1:
            raise OSError("frame cache unreadable")
        return draw(step, n)

    dm.draw = failing
    try:
        pre.get(0)
        with pytest.raises(OSError, match="unreadable"):
            pre.get(1)
        assert pre._pending is None
    finally:
        pre.close()  # nothing pending, nothing raised again
    assert calls == [0, 1]
