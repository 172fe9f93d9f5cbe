"""Assemble a run from its config: dataparser -> splits -> datamanager -> model, recording what was built and why."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from darenerf_plugin.data.datamanager import DataManager
from darenerf_plugin.data.dataparser import DataParser, check_splits, drop_single_time
from darenerf_plugin.engine.train_config import TrainConfig
from darenerf_plugin.errors import ConfigError
from darenerf_plugin.kernels import native
from darenerf_plugin.models.base import Model, ModelContext
from darenerf_plugin.utils import heap


@dataclasses.dataclass
class Component:
    """One built component and the reason it was chosen (printed at start, saved in components.json)."""

    component: str
    choice: str
    why: str


def resolve_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for but no CUDA device is available")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


class Pipeline:
    """Everything a run needs, built from a :class:`TrainConfig`.

    Args:
        config: the run config (its ``dataparser.data`` must point at the dataset).
        device: torch device.
        training: build the training sampler (eval and render skip it).
        cache_dir: a folder for derived caches (importance weights); None = the run folder's ``cache/``.
    """

    def __init__(self, config: TrainConfig, device: torch.device, training: bool = True,
                 cache_dir: Path | None = None):
        self.config = config
        self.device = device
        self.parser: DataParser = config.dataparser.setup()
        self.train = self.parser.get_outputs("train")
        self.test = self.parser.get_outputs("test")
        self.single_time_why = drop_single_time(self.train, self.test)
        check_splits(self.train, self.test)
        if training:
            # decode now: a corrupt image of any split fails before anything is written (a broken test image
            # would otherwise surface only in the final evaluation, after the run has trained)
            self.train.images.load_all()
            self.test.images.verify()
        self.datamanager: DataManager = config.datamanager.setup(
            train=self.train, test=self.test, max_steps=config.max_steps, device=device,
            cache_dir=None if cache_dir is None else str(cache_dir), training=training)
        plan = self.datamanager.plan
        ctx = ModelContext(scene_box=plan.box, near=plan.near, far=plan.far, ndc=plan.ndc,
                           dynamic=self.train.dynamic, num_times=self.train.num_times, max_steps=config.max_steps)
        self.model: Model = config.model.setup(context=ctx).to(device)
        if device.type == "cpu":
            # build (or wait for) the compiled CPU kernel now, not inside the first step: its minutes of compiling
            # or waiting would otherwise count as training (or rendering) time
            native.available()
        self.components = self._components()

    def _components(self) -> list[Component]:
        from darenerf_plugin import registry

        parser_name = registry.component_name_of(type(self.config.dataparser)) or type(self.config.dataparser).__name__
        comps = [Component("dataparser", parser_name, f"{self.train.family} data: {len(self.train.images)} training "
                           f"images {self.train.images.hw[1]}x{self.train.images.hw[0]}")]
        if self.train.metadata.get("resolution"):  # the parser's automatic downscaling, and why
            h, w = self.train.images.hw
            comps.append(Component("resolution", f"{w}x{h}", str(self.train.metadata["resolution"])))
        if self.config.preset_why:
            comps.insert(0, Component("preset", self.config.preset, self.config.preset_why))
        cameras = getattr(self.train.images, "cameras", None)
        if cameras:  # video: frame and weight caches live outside the dataset
            comps.append(Component("cache", str(cameras[0].path.parent.parent),
                                   "frame and importance-weight caches (--dataparser.cache-root moves them)"))
        if self.single_time_why:
            comps.append(Component("times", "none", f"{self.single_time_why}: a still scene, trained as a static "
                                   "one (no time planes)"))
        comps += [Component(*note) for note in self.model.components()]
        comps += [Component(*note) for note in self.datamanager.notes]
        world_box = self.train.metadata.get("world_box")
        if world_box and not self.datamanager.plan.ndc:  # the forward-facing parsers' box, used without NDC only
            comps.append(Component("scene box", *world_box))
        if self.device.type == "cpu":
            why = {"keep": ": freed step buffers reused, not faulted in again from the OS each step", "system": ""}
            comps.append(Component("cpu heap", heap.current(),
                                   f"--cpu-heap {self.config.cpu_heap}{why[self.config.cpu_heap]}"))
        return comps
