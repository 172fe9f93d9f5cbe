"""Rebuild a trained run from its folder (config.json + latest checkpoint) for evaluation and rendering."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from darenerf_plugin.configs import serialize
from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.engine.pipeline import Pipeline, resolve_device
from darenerf_plugin.engine.run_dir import load_run_config
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError
from darenerf_plugin.utils import heap


@dataclasses.dataclass
class LoadedRun:
    """A run rebuilt for inference."""

    run: Path
    config: TrainConfig
    pipeline: Pipeline
    step: int
    train_seconds: float
    checkpoint: Path


def load_run(run: Path, device: str = "auto", checkpoint: Path | None = None) -> LoadedRun:
    """Rebuild the pipeline of ``run`` and load its latest (or the given) checkpoint.

    The config is read from JSON (no pickle); the dataset is re-read from the path recorded in it.
    """
    run = Path(run)
    config = load_run_config(run)
    saved_config = serialize.to_dict(config)
    dev = resolve_device(device)
    if checkpoint is not None:
        path, data = checkpoint, ckpt.load_checkpoint(checkpoint, map_location=dev)
    else:  # an unreadable newest checkpoint is skipped with a warning naming it (and left in place)
        found = ckpt.newest_readable(run, map_location=dev)
        if found is None:
            raise ConfigError(f"{run}: no checkpoint to load (has the run trained a step?)")
        path, data = found
    if config.datamanager.ndc == "auto":
        # rebuild in the ray space the run was trained in, whatever the automatic choice says today
        trained_ndc = data["trainer"].get("ndc")
        if trained_ndc is not None:
            dm = dataclasses.replace(config.datamanager, ndc="on" if trained_ndc else "off")
        else:  # a checkpoint from before ray spaces were recorded: NDC then went to every forward-facing capture
            dm = dataclasses.replace(config.datamanager, ndc_min_cameras=0)
        config = dataclasses.replace(config, datamanager=dm)
    torch.manual_seed(config.seed)
    heap.configure(config.cpu_heap)
    pipeline = Pipeline(config, dev, training=False)
    ckpt.check_matches(path, data, saved_config, pipeline.model)
    ckpt.load_model_state(pipeline.model, data["model"], source=path)
    pipeline.model.eval()
    return LoadedRun(run, config, pipeline, int(data["step"]), float(data["trainer"]["train_seconds"]), path)
