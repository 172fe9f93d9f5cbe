"""Every registered method trains 2 steps on a micro scene of each kind it serves (taken from the registry)."""

import dataclasses
import json
import math

import pytest
import torch

from darenerf_plugin import registry
from darenerf_plugin.launch import build_config
from darenerf_plugin.engine.trainer import Trainer
from darenerf_plugin.models.radiance import RadianceModelConfig
from darenerf_plugin.utils import heap

CASES = [(m, kind) for m in registry.names(registry.METHOD_GROUP)
         for kind in registry.method(m).scene_kinds]


def micro(cfg, out):
    cfg.output_dir = out
    cfg.max_steps = 2
    cfg.datamanager.batch_size = 64
    cfg.eval_images = 1
    cfg.log_every = 1
    if isinstance(cfg.model, RadianceModelConfig):
        cfg.model.grid = dataclasses.replace(cfg.model.grid, init_voxels=16**3, final_voxels=24**3,
                                             upsample_steps=(1,), time_init=4, time_final=6)
        cfg.model.occupancy = dataclasses.replace(cfg.model.occupancy, update_steps=(1,), num_times=2)
    return cfg


@pytest.mark.parametrize("method,kind", CASES)
def test_method_trains_two_steps(method, kind, static_scene, dynamic_scene, tmp_path):
    scene = dynamic_scene if kind == "dynamic" else static_scene
    cfg = micro(build_config(method, ["--data", str(scene)]), tmp_path / "run")
    run = Trainer(cfg, quiet=True).train()
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in lines if "loss" in r]
    assert len(losses) == 2 and all(math.isfinite(v) for v in losses)
    assert (run / "checkpoints" / "step-000000002.pt").is_file()
    comps = {c["component"]: c for c in json.loads((run / "components.json").read_text())}
    assert ("spatio-temporal" in comps["field"]["why"]) == (kind == "dynamic")
    assert comps["background"]["choice"] == "white"
    # the process heap this CPU run trained with, as the heap module reports it
    assert comps["cpu heap"]["choice"] == heap.current() and "--cpu-heap keep" in comps["cpu heap"]["why"]
    # what --mixed-precision auto resolved to on this CPU, and why
    from darenerf_plugin.utils.cpu import bf16_instructions

    assert comps["precision"]["choice"] == "fp32" and comps["precision"]["why"].startswith("auto on CPU: fp32")
    assert ("this CPU computes bf16" in comps["precision"]["why"]) == bool(bf16_instructions())
