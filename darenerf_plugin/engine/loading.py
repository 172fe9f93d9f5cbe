"""Rebuild a trained run from its folder (config.json + latest checkpoint) for evaluation and rendering."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import torch

from darenerf_plugin.configs import serialize
from darenerf_plugin.engine import checkpoint as ckpt
from darenerf_plugin.engine.pipeline import Pipeline, resolve_device
from darenerf_plugin.engine.run_dir import CONFIG_FILE, load_run_config
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError, FileError, RunWarning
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
    checkpoint_warnings: list[str] = dataclasses.field(default_factory=list)
    """Why newer checkpoints were passed over (unreadable ones), as warned; eval.json records them."""


def load_run(run: Path, device: str = "auto", checkpoint: Path | None = None, data: Path | None = None) -> LoadedRun:
    """Rebuild the pipeline of ``run`` and load its latest (or the given) checkpoint.

    The config is read from JSON (no pickle); the dataset is re-read from the path recorded in it, or from ``data``
    when it has moved (the same scene in another folder: the checkpoint is still checked against config.json).
    """
    run = Path(run)
    config = load_run_config(run)
    saved_config = serialize.to_dict(config)
    if data is not None:
        data = Path(data).expanduser().resolve()
        if not data.is_dir():
            raise FileError(data, None, "--data: not a dataset folder")
        config = dataclasses.replace(config, data=data, dataparser=dataclasses.replace(config.dataparser, data=data))
    elif not Path(config.data).is_dir():
        raise FileError(run / CONFIG_FILE, "data", f"the dataset the run was trained on, {config.data}, is gone "
                                                   f"(moved? pass its new folder with --data)")
    dev = resolve_device(device)
    skipped: list[str] = []
    if checkpoint is not None:
        path, state = checkpoint, ckpt.load_checkpoint(checkpoint, map_location=dev)
    else:  # an unreadable newest checkpoint is skipped with a warning naming it (and left in place)
        caught: list[warnings.WarningMessage] = []
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", RunWarning)
                found = ckpt.newest_readable(run, map_location=dev)
        finally:  # said again outside the recording, also when no readable checkpoint is left
            for w in caught:
                warnings.warn(w.message, w.category, stacklevel=2)
                if issubclass(w.category, RunWarning):
                    skipped.append(str(w.message))
        if found is None:
            raise ConfigError(f"{run}: no checkpoint to load (has the run trained a step?)")
        path, state = found
    if config.datamanager.ndc == "auto":
        # rebuild in the ray space the run was trained in, whatever the automatic choice says today
        trained_ndc = state["trainer"].get("ndc")
        if trained_ndc is not None:
            dm = dataclasses.replace(config.datamanager, ndc="on" if trained_ndc else "off")
        else:  # a checkpoint from before ray spaces were recorded: NDC then went to every forward-facing capture
            dm = dataclasses.replace(config.datamanager, ndc_min_cameras=0)
        config = dataclasses.replace(config, datamanager=dm)
    torch.manual_seed(config.seed)
    heap.configure(config.cpu_heap)
    pipeline = Pipeline(config, dev, training=False)
    ckpt.check_matches(path, state, saved_config, pipeline.model)
    ckpt.load_model_state(pipeline.model, state["model"], source=path)
    pipeline.model.eval()
    return LoadedRun(run, config, pipeline, int(state["step"]), float(state["trainer"]["train_seconds"]), path,
                     skipped)
