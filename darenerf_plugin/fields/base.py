"""The field interface: density and colour at normalised points, plus the hooks the pipeline calls."""

import abc
import dataclasses
from typing import Any

from jaxtyping import Float
from torch import Tensor, nn

from darenerf_plugin.configs.base import InstantiateConfig


@dataclasses.dataclass(frozen=True)
class FieldContext:
    """What the pipeline tells a field about the scene when building it.

    Attributes:
        dynamic: the scene has times; the field must model time (time planes only when this is True).
        num_times: distinct training times.
        grid_reso: initial (X, Y, Z) voxel resolution of the coarse-to-fine schedule.
        time_reso: initial time resolution (dynamic scenes).
    """

    dynamic: bool
    num_times: int
    grid_reso: tuple[int, int, int]
    time_reso: int


@dataclasses.dataclass
class FieldConfig(InstantiateConfig):
    """Base config of fields."""


class Field(nn.Module, abc.ABC):
    """A radiance field over the normalised scene box [-1, 1]^3 (and time in [-1, 1] for dynamic scenes).

    The pipeline calls :meth:`prepare` once per step (or per rendered image), then :meth:`density` and
    :meth:`color` on compacted sample lists with the state it returned (e.g. planes decoded once).
    """

    def __init__(self, config: FieldConfig, context: FieldContext):
        super().__init__()
        self.config = config
        self.context = context

    def prepare(self) -> Any:
        """Per-step state shared by all density/colour calls of the step (default: none)."""
        return None

    def detach_state(self, state: Any) -> tuple[Any, list[tuple[Tensor, Tensor]]] | None:
        """``state`` with its tensors replaced by detached leaves, and the ``(tensor, leaf)`` pairs, so several
        training passes can share one :meth:`prepare` (see ``Model.prepare_passes``). None: not supported."""
        return None

    @abc.abstractmethod
    def density(self, state: Any, x: Float[Tensor, "p 3"], t: Float[Tensor, "p 1"] | None) -> Float[Tensor, " p"]:
        """Volume density sigma >= 0 at normalised points ``x`` (and times ``t`` in [-1, 1])."""

    @abc.abstractmethod
    def color(
        self, state: Any, x: Float[Tensor, "p 3"], t: Float[Tensor, "p 1"] | None, d: Float[Tensor, "p 3"]
    ) -> Float[Tensor, "p 3"]:
        """RGB in [0, 1] at points ``x`` seen along unit directions ``d``."""

    @abc.abstractmethod
    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """Parameters per optimiser group: ``"grid"`` (planes, lines, masks), ``"grid_lowpass"`` and
        ``"grid_highpass"`` (wavelet lowpass and oriented-subband coefficients, rates scaled by
        ``--optim.lowpass-lr-scale`` / ``--optim.highpass-lr-scale``) and ``"net"`` (MLPs, bases)."""

    def losses(self, state: Any, scale: float) -> dict[str, Tensor]:
        """Weighted regularisers of the field's parameters (TV, L1, mask ...), counted once per training step
        however many passes it takes; ``scale`` is the current learning-rate decay factor."""
        return {}

    def resample(self, reso: tuple[int, int, int], time_reso: int, crop: Tensor | None = None) -> bool:
        """Resample to a new voxel (and time) resolution; ``crop`` is the new box in old normalised coordinates
        ((2, 3) in [-1, 1]) when the scene box shrinks. Returns True if parameters were replaced."""
        return False

    def time_knots(self) -> int:
        """How many time nodes the field interpolates between over t in [-1, 1] (1 for a static field): a dynamic
        field's density is piecewise linear in time between evenly spaced nodes."""
        return 1

    def on_occupancy_update(self, count: int) -> None:
        """Called after the n-th occupancy-grid update (TensoRF lowers its L1 weight after the first)."""

    def stats(self) -> dict[str, float]:
        """Scalars worth logging."""
        return {}

    def components(self) -> list[tuple[str, str, str]]:
        """(component, choice, why) of what the field built from the scene (printed and recorded in the run
        folder's components.json)."""
        doc = (type(self.config).__doc__ or "").strip()
        return [("field", registered_name(self.config), doc.splitlines()[0] if doc else "")]


def registered_name(config: object) -> str:
    """The name a component config is registered under (``fields/plane-field``), else its class name."""
    from darenerf_plugin import registry  # lazy: the registry loads plugins, which import fields

    return registry.component_name_of(type(config)) or type(config).__name__
