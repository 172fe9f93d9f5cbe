"""Pixel samplers: which training pixels each batch draws."""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import torch
from torch import Tensor

from darenerf_plugin.configs.base import InstantiateConfig, builds
from darenerf_plugin.data.dataparser import DataparserOutputs


@dataclasses.dataclass(frozen=True)
class SamplerContext:
    """Run facts a sampler may need.

    Attributes:
        max_steps: length of the run (staged samplers scale their stages with it).
        candidates: flat pixel indices worth sampling (rays that hit the scene box), or None for all pixels.
        cache_dir: a folder where samplers may cache derived data (e.g. importance weights), or None.
    """

    max_steps: int
    candidates: Tensor | None = None
    cache_dir: str | None = None


@dataclasses.dataclass
class PixelSamplerConfig(InstantiateConfig):
    """Base config of pixel samplers."""


def sampler_choices() -> Any:
    """Every registered pixel sampler (``darenerf.samplers``) as a subcommand of the command line:
    ``datamanager.sampler:uniform``, ``datamanager.sampler:hierarchical`` (video only) and any a plugin registers.
    Read when the CLI is built, so a plugin's sampler is a choice as soon as it is installed."""
    from darenerf_plugin import registry  # lazy: the registry imports plugins, which import this module

    return registry.subcommand_choices("darenerf.samplers", PixelSamplerConfig)


class PixelSampler(abc.ABC):
    """Draws flat pixel indices ``image * H * W + row * W + col`` into the training split."""

    def __init__(self, config: PixelSamplerConfig, data: DataparserOutputs, context: SamplerContext):
        self.config = config
        self.data = data
        self.context = context

    @abc.abstractmethod
    def sample(self, n: int, step: int, generator: torch.Generator) -> Tensor:
        """``n`` flat pixel indices (int64, CPU) for training step ``step``."""

    def prepare(self) -> None:
        """Compute what sampling needs before the first batch (e.g. importance weights); the trainer calls it
        before the training clock starts. Default: nothing."""

    def describe(self) -> str:
        """What the sampler draws (components.json's "choice")."""
        return type(self).__name__

    def reason(self) -> str:
        """Why, where the data decided part of it (components.json's "why"); default: nothing."""
        return ""


@dataclasses.dataclass
class UniformPixelSamplerConfig(PixelSamplerConfig):
    """Uniform random pixels over all training images (and times)."""


@builds(UniformPixelSamplerConfig)
class UniformPixelSampler(PixelSampler):
    def sample(self, n: int, step: int, generator: torch.Generator) -> Tensor:
        cand = self.context.candidates
        if cand is not None:
            return cand[torch.randint(len(cand), (n,), generator=generator)]
        h, w = self.data.images.hw
        return torch.randint(len(self.data.images) * h * w, (n,), generator=generator)

    def describe(self) -> str:
        return "uniform random pixels"
