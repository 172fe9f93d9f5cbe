"""The model interface the trainer drives."""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import torch
from torch import Tensor, nn

from darenerf_plugin.configs.base import InstantiateConfig
from darenerf_plugin.data.batch import RayBatch


@dataclasses.dataclass(frozen=True)
class ModelContext:
    """What the pipeline knows about the scene when it builds a model.

    Attributes:
        scene_box: (2, 3) box (world units, or NDC units when ``ndc``).
        near: near bound (NDC: 0).
        far: far bound (NDC: 1).
        ndc: rays are in normalised device coordinates.
        dynamic: the scene has times.
        num_times: distinct training times.
        max_steps: length of the training run (schedules scale with it where configured).
    """

    scene_box: tuple[tuple[float, float, float], tuple[float, float, float]]
    near: float
    far: float
    ndc: bool
    dynamic: bool
    num_times: int
    max_steps: int


@dataclasses.dataclass
class ModelConfig(InstantiateConfig):
    """Base config of models."""


class Model(nn.Module, abc.ABC):
    """A model renders ray batches and defines its losses and schedules."""

    def __init__(self, config: ModelConfig, context: ModelContext):
        super().__init__()
        self.config = config
        self.context = context

    @abc.abstractmethod
    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """Parameters per optimiser group (``"grid"``, ``"net"``)."""

    def before_step(self, step: int) -> list[str]:
        """Run the schedule events due at ``step`` (before its forward pass). Returns what happened, e.g.
        ``["upsample"]``; any event that replaces parameters must include ``"params"`` so the trainer rebuilds
        the optimiser."""
        return []

    def samples_per_ray(self) -> int | None:
        """Sample slots per ray at the current resolution (None when the model does not know): sizes the
        trainer's automatic training passes."""
        return None

    def prepare_passes(self) -> tuple[Any, list[tuple[Tensor, Tensor]]] | None:
        """For a step trained in several passes: the state shared by all passes, computed once (e.g. planes
        decoded once), and ``(computed, leaf)`` pairs. Every pass gets ``forward(..., state=state)``; the state holds
        the detached leaves, and after the last pass the trainer back-propagates the leaves' accumulated gradients
        through the computed tensors once. None (the default): each pass prepares its own state."""
        return None

    @abc.abstractmethod
    def forward(self, batch: RayBatch, jitter: bool = True, state: Any = None) -> dict[str, Tensor]:
        """Render a batch: at least ``rgb`` (R, 3). ``state``: from :meth:`prepare_passes` (None: prepare it)."""

    @abc.abstractmethod
    def losses(self, outputs: dict[str, Tensor], batch: RayBatch, lr_scale: float) -> dict[str, Tensor]:
        """Weighted losses; the trainer sums them."""

    @torch.no_grad()
    def render(self, batch: RayBatch, chunk: int = 4096) -> dict[str, Tensor]:
        """Render many rays without gradients, in chunks."""
        outs: dict[str, list[Tensor]] = {}
        for s in range(0, len(batch), chunk):
            for k, v in self.forward(batch.slice(s, s + chunk), jitter=False).items():
                if v.ndim >= 1 and v.shape[0] == min(chunk, len(batch) - s):
                    outs.setdefault(k, []).append(v)
        return {k: torch.cat(v) for k, v in outs.items()}

    def stats(self) -> dict[str, float]:
        return {}

    def components(self) -> list[tuple[str, str, str]]:
        """(component, choice, why) of what was built (printed and recorded in the run folder)."""
        return []
