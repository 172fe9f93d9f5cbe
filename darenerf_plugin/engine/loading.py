"""Rebuild a trained run from its folder (config.json + latest checkpoint) for evaluation and rendering."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.engine.pipeline import Pipeline, resolve_device
from darenerf_plugin.engine.run_dir import load_run_config
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError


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
    path = checkpoint or ckpt.latest_checkpoint(run)
    if path is None:
        raise ConfigError(f"{run}: no checkpoint to load (has the run trained a step?)")
    dev = resolve_device(device)
    data = ckpt.load_checkpoint(path, map_location=dev)
    if config.datamanager.ndc == "auto":
        # rebuild in the ray space the run was trained in, whatever the automatic choice says today
        trained_ndc = data["trainer"].get("ndc")
        if trained_ndc is not None:
            dm = dataclasses.replace(config.datamanager, ndc="on" if trained_ndc else "off")
        else:  # a checkpoint from before ray spaces were recorded: NDC then went to every forward-facing capture
            dm = dataclasses.replace(config.datamanager, ndc_min_cameras=0)
        config = dataclasses.replace(config, datamanager=dm)
    torch.manual_seed(config.seed)
    pipeline = Pipeline(config, dev, training=False)
    ckpt.load_model_state(pipeline.model, data["model"])
    pipeline.model.eval()
    return LoadedRun(run, config, pipeline, int(data["step"]), float(data["trainer"]["train_seconds"]), path)
