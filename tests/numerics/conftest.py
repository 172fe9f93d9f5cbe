"""Shared builders of the numerical hard-case suite: a tiny RadianceModel, the hard rays of the unit box, and
finiteness / gradient helpers.

Everything here is small on purpose (8^3 grids, 2-3 components, an 8-wide colour MLP): the suite runs on 2 shared
CPU cores in well under a minute, and a hard case is hard because of its numbers, not its size.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from pathlib import Path

import pytest
import torch
from torch import Tensor, nn

from darenerf_plugin.data.batch import RayBatch
from darenerf_plugin.fields.mlp import ColorMLPConfig
from darenerf_plugin.fields.plane_field import PlaneFieldConfig
from darenerf_plugin.models.base import ModelContext
from darenerf_plugin.models.radiance import GridScheduleConfig, OccupancyConfig, RadianceModel, RadianceModelConfig
from darenerf_plugin.planes.dare import DarePlaneConfig
from darenerf_plugin.planes.dense import DensePlaneConfig

UNIT_BOX = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
R3 = 1.0 / math.sqrt(3.0)
R2 = 1.0 / math.sqrt(2.0)
HERE = Path(__file__).parent


def pytest_collection_modifyitems(config, items):
    """Silence torch's one-time "Converting a tensor with requires_grad=True to a scalar" warning in this folder:
    the assertions read scalars off tensors whose gradients the same test checks afterwards."""
    mark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad=True to a scalar")
    for item in items:
        if HERE in Path(str(item.path)).parents:
            item.add_marker(mark)


@pytest.fixture(autouse=True)
def _single_thread():
    """One intra-op thread: the tensors are tiny, and on a shared 2-core machine a second OpenMP thread only waits
    for a descheduled sibling (same reasoning as tests/wavelets/conftest.py)."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def build_model(
    planes: str = "dense",
    dynamic: bool = False,
    ndc: bool = False,
    near: float = 0.0,
    far: float = 10.0,
    density_shift: float = 0.0,
    density_activation: str = "softplus",
    distance_scale: float = 1.0,
    init_voxels: int = 8**3,
    seed: int = 0,
    box=UNIT_BOX,
) -> RadianceModel:
    """A tiny RadianceModel built the way the pipeline builds one (``RadianceModelConfig(...).setup(context=...)``).

    ``planes`` is ``"dense"`` (HexPlane / TensoRF) or ``"dare"`` (DTCWT coefficients, DaReNeRF). With the default
    shift 0 and distance scale 1 the density is about softplus(0) = 0.7, so a ray through the unit box keeps
    roughly a quarter of its transmittance: weights are neither all zero nor all on the first sample.
    """
    pcfg = DarePlaneConfig() if planes == "dare" else DensePlaneConfig()
    field = PlaneFieldConfig(planes=pcfg, density_components=(2, 2, 2), app_components=(3, 3, 3), app_dim=4,
                             density_activation=density_activation,  # type: ignore[arg-type]
                             density_shift=density_shift,
                             init_scale=0.5, mlp=ColorMLPConfig(hidden=8))
    cfg = RadianceModelConfig(
        field=field,
        grid=GridScheduleConfig(init_voxels=init_voxels, final_voxels=init_voxels, upsample_steps=(),
                                time_init=4, time_final=4),
        occupancy=OccupancyConfig(update_steps=()),
        distance_scale=distance_scale,
    )
    ctx = ModelContext(scene_box=box, near=near, far=far, ndc=ndc, dynamic=dynamic, num_times=4, max_steps=10)
    torch.manual_seed(seed)
    model = cfg.setup(context=ctx)
    assert isinstance(model, RadianceModel)
    return model


def build_wall_model(thin: float, wall: float, planes_dtype: torch.dtype = torch.float32) -> RadianceModel:
    """A thin medium in front of a dense wall: a dense-plane model (relu density, TensoRF's distance scale 25) whose
    only non-zero density pair is an XY plane equal to ``thin`` for x < 0 and ``wall`` for x > 0 (bilinear ramp
    between) times a Z line of ones, so sigma = 2 * thin, then 2 * wall, along a ray travelling in +x."""
    model = build_model(planes="dense", density_activation="relu", distance_scale=25.0)
    with torch.no_grad():
        for t in list(model.field.planes.texels)[:3] + list(model.field.lines.texels)[:3]:
            t.zero_()
        plane = model.field.planes.texels[0]
        w = plane.shape[-1]
        plane[..., : w // 2] = thin
        plane[..., w // 2:] = wall
        model.field.lines.texels[0].fill_(1.0)
    return model.to(planes_dtype)


WALL_RAYS = (torch.tensor([[-3.0, 0.1, 0.2], [-3.0, -0.3, 0.5], [-3.0, 0.7, -0.6]]),
             torch.tensor([[1.0, 0.0, 0.0]] * 3))


@pytest.fixture
def make_wall_model() -> Callable[..., RadianceModel]:
    return build_wall_model


@pytest.fixture
def wall_rays() -> tuple[Tensor, Tensor]:
    """Rays along +x through the thin medium into the wall of :func:`build_wall_model` (float32)."""
    return WALL_RAYS[0].clone(), WALL_RAYS[1].clone()


@pytest.fixture
def make_model() -> Callable[..., RadianceModel]:
    """Factory of tiny models; see :func:`build_model`."""
    return build_model


def make_batch(origins: Tensor, dirs: Tensor, dynamic: bool = False, background: float | None = 1.0) -> RayBatch:
    """A RayBatch with a constant background (None: no compositing) and, for dynamic scenes, times in [0, 1]."""
    r = origins.shape[0]
    times = torch.linspace(0, 1, r, dtype=origins.dtype) if dynamic else None
    bg = None if background is None else torch.full((r, 3), background, dtype=origins.dtype)
    return RayBatch(origins=origins, dirs=dirs, times=times, background=bg)


@pytest.fixture
def batch_of() -> Callable[..., RayBatch]:
    return make_batch


def _rays(pairs: list[tuple[tuple[float, float, float], tuple[float, float, float]]]) -> tuple[Tensor, Tensor]:
    o = torch.tensor([p[0] for p in pairs], dtype=torch.float64)
    d = torch.tensor([p[1] for p in pairs], dtype=torch.float64)
    return o, d


def hard_ray_sets() -> dict[str, tuple[Tensor, Tensor]]:
    """Named sets of (origins, unit dirs) against the unit box [-1, 1]^3, in float64 (tests cast them).

    Every direction here has at least one component that is exactly zero or passes through a face, an edge or a
    corner of the box."""
    axis = []
    for i in range(3):
        for s in (1.0, -1.0):
            o, d = [0.25, -0.25, 0.5], [0.0, 0.0, 0.0]
            o[i] = -3.0 * s
            d[i] = s
            axis.append((tuple(o), tuple(d)))
    # -0.0 components: the same rays, with the zero components negated
    axis_neg0 = [(o, tuple(-0.0 if c == 0 else c for c in d)) for o, d in axis]
    return {
        "axis_aligned": _rays(axis),
        "axis_aligned_negative_zero": _rays(axis_neg0),
        "miss": _rays([
            ((3.0, 0.0, 0.0), (1.0, 0.0, 0.0)),  # points away
            ((3.0, 0.0, 0.0), (0.0, 0.0, 1.0)),  # parallel to the x slab, outside it
            ((0.0, 3.0, 3.0), (1.0, 0.0, 0.0)),  # beside the box
            ((2.0, 2.0, 0.0), (-R2, R2, 0.0)),  # oblique, passes a vertical edge at a distance
        ]),
        "tangent_to_face": _rays([
            ((-3.0, 0.0, 1.0), (1.0, 0.0, 0.0)),  # lies in the top face z = 1
            ((-3.0, -1.0, -1.0), (0.8, 0.6, 0.0)),  # oblique, in the bottom face z = -1, entering at an edge
        ]),
        "along_edge": _rays([((-3.0, 1.0, 1.0), (1.0, 0.0, 0.0))]),  # on the edge y = z = 1
        "through_edge_point": _rays([((0.0, 0.0, 2.0), (0.0, R2, -R2))]),  # touches the edge y = z = 1 at x = 0
        "through_corner": _rays([
            ((0.0, 0.0, 2.0), (R3, R3, -R3)),  # touches only the corner (1, 1, 1)
            ((2.0, 0.0, 1.0), (-R2, R2, 0.0)),  # in the plane of the top face, touches only its corner (1, 1, 1)
        ]),
        "inside": _rays([
            ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
            ((0.3, -0.2, 0.1), (0.0, -1.0, 0.0)),
            ((0.5, 0.5, 0.5), (-R3, -R3, -R3)),
            ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)),  # on a face, looking in
        ]),
    }


@pytest.fixture
def hard_rays() -> dict[str, tuple[Tensor, Tensor]]:
    return hard_ray_sets()


def all_finite(tensors: Iterable[Tensor | None]) -> bool:
    return all(t is None or bool(torch.isfinite(t).all()) for t in tensors)


def param_grads(model: nn.Module, loss: Tensor) -> list[Tensor]:
    """Gradients of ``loss`` for every parameter (zeros where a parameter is unused, and for all of them when no
    ray of the batch reached the field, so that the loss is a constant without a graph)."""
    params = [p for p in model.parameters() if p.requires_grad]
    if not loss.requires_grad:
        return [torch.zeros_like(p) for p in params]
    grads = torch.autograd.grad(loss, params, allow_unused=True)
    return [torch.zeros_like(p) if g is None else g for p, g in zip(params, grads)]


@pytest.fixture
def grads_of() -> Callable[[nn.Module, Tensor], list[Tensor]]:
    return param_grads


@pytest.fixture
def finite() -> Callable[[Iterable[Tensor | None]], bool]:
    return all_finite
