"""The model interface the trainer drives."""

from __future__ import annotations

import abc
import dataclasses
from typing import Any, Literal

import torch
from torch import Tensor, nn

from darenerf_plugin.configs.base import InstantiateConfig
from darenerf_plugin.data.batch import RayBatch


# sample slots per automatic rendering chunk on CPU, and rays per chunk on CUDA (Model.render_chunk)
AUTO_RENDER_SAMPLES = 2**19
CUDA_RENDER_CHUNK = 8192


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


@dataclasses.dataclass(frozen=True)
class Loss:
    """One weighted loss term and how the trainer reduces it over a step (nerfstudio's ``get_loss_dict`` entry).

    A step may be trained in several passes over parts of its ray batch (``TrainConfig.train_chunk``); the trainer
    reads ``reduction`` to make the accumulated gradient that of one pass over the whole batch.
    """

    value: Tensor
    """The weighted scalar."""
    reduction: Literal["ray_mean", "step"]
    """``ray_mean``: a mean over the pass's rays; each pass contributes it weighted by its share of the batch, so
    the step sees the mean over all rays. ``step``: a term of the parameters only (TV, L1, mask loss), the same in
    every pass; it is counted once per step."""


def ray_mean(value: Tensor) -> Loss:
    """A loss that is a mean over the rays of the batch it was computed on (see :class:`Loss`)."""
    return Loss(value, "ray_mean")


def per_step(value: Tensor) -> Loss:
    """A loss counted once per step, however many passes the step takes (see :class:`Loss`)."""
    return Loss(value, "step")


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
        """Parameters per optimiser group (``"grid"``, ``"grid_lowpass"``, ``"grid_highpass"``, ``"net"``)."""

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
    def losses(self, outputs: dict[str, Tensor], batch: RayBatch, lr_scale: float) -> dict[str, Loss]:
        """Weighted loss terms, each declaring its reduction (:func:`ray_mean` or :func:`per_step`); the trainer
        sums them. ``lr_scale`` is the current learning-rate decay factor."""

    def train_metrics(self, losses: dict[str, float]) -> dict[str, float]:
        """Scalars to log derived from a step's reduced loss values (e.g. the training PSNR of the MSE)."""
        return {}

    def render_chunk(self, device: torch.device) -> int:
        """Rays per chunk of an automatic (``chunk=-1``) :meth:`render`: on CPU about :data:`AUTO_RENDER_SAMPLES`
        sample slots (the per-sample tensors of 8192-ray chunks, several hundred MB at hundreds of samples per
        ray, made rendering 1.7-2x slower than ~1000-ray chunks; BENCHMARKS.md, "Rendering chunk size on CPU"),
        on CUDA :data:`CUDA_RENDER_CHUNK`."""
        spr = self.samples_per_ray()
        if device.type == "cuda" or not spr:
            return CUDA_RENDER_CHUNK
        return max(64, AUTO_RENDER_SAMPLES // spr)

    def render_state(self) -> Any:
        """The ``state`` every chunk of one :meth:`render` shares (called without gradients; None: each chunk
        prepares its own)."""
        return None

    @torch.no_grad()
    def render(self, batch: RayBatch, chunk: int = -1) -> dict[str, Tensor]:
        """Render many rays without gradients, in chunks of ``chunk`` rays (-1: :meth:`render_chunk`)."""
        if chunk == -1:
            chunk = self.render_chunk(batch.origins.device)
        elif chunk < 1:
            raise ValueError(f"chunk must be -1 (automatic) or a ray count >= 1, got {chunk}")
        outs: dict[str, list[Tensor]] = {}
        state = self.render_state()
        for s in range(0, len(batch), chunk):
            n = min(chunk, len(batch) - s)
            for k, v in self.forward(batch.slice(s, s + chunk), jitter=False, state=state).items():
                # per-ray outputs only (rgb, depth, accumulation ...): not per-batch counts or the decoded state
                if isinstance(v, Tensor) and v.ndim >= 1 and v.shape[0] == n and not k.startswith("_"):
                    outs.setdefault(k, []).append(v)
        return {k: torch.cat(v) for k, v in outs.items()}

    def stats(self) -> dict[str, float]:
        return {}

    def components(self) -> list[tuple[str, str, str]]:
        """(component, choice, why) of what was built (printed and recorded in the run folder)."""
        return []
