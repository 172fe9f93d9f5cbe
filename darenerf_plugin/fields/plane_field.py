"""The paired-plane field shared by HexPlane, TensoRF-VM and DaReNeRF.

Three pairs k = 1..3, each a spatial plane P_k over two axes times a *partner* over the remaining axis v_k:

=====  =============  ==========  =================================================================
 k     plane axes     partner     dynamic scene (HexPlane)            static scene (TensoRF VM)
=====  =============  ==========  =================================================================
 1     XY             Z           ZT plane (G_z x T), sampled (t, z)   Z line (G_z x 1)
 2     XZ             Y           YT plane (G_y x T), sampled (t, y)   Y line (G_y x 1)
 3     YZ             X           XT plane (G_x x T), sampled (t, x)   X line (G_x x 1)
=====  =============  ==========  =================================================================

A TensoRF line is a HexPlane time plane of width 1, so one class serves both; whether the partners have a time
axis is decided by the scene (``FieldContext.dynamic``): time planes only when the scene has times.

Fusion (HexPlane "multiply, then concat"): f_k = P_k(u_k) * Q_k(v_k, t); density = sum_k <w_k, f_k> (w_k learned
and initialised to 1 as in HexPlane_Slim, or fixed to 1 as TensoRF's plain sum), then softplus(. + shift) or relu;
appearance = V^RF . concat_k f_k (a bias-free linear map to ``app_dim``), decoded by the colour MLP.

How the 2-D planes are stored is the job of the plane parameterisation (``planes``): a dense grid for the
baselines, DTCWT coefficients for DaReNeRF. All 2-D planes of the field (12 for a dynamic scene, 6 for a static
one) live in one parameterisation, so they are decoded together, once per step. Lines are always dense (a 1-D
signal has no 2-D wavelet transform; DaReNeRF's static variant keeps TensoRF's lines).
"""

import dataclasses
from collections.abc import Iterator
from typing import Annotated, Any, Literal

import torch
import tyro
import torch.nn.functional as F
from torch import Tensor, nn

from darenerf_plugin.configs.base import builds
from darenerf_plugin.configs.checks import at_least
from darenerf_plugin.fields.base import Field, FieldConfig, FieldContext, registered_name
from darenerf_plugin.fields.mlp import ColorMLP, ColorMLPConfig
from darenerf_plugin.kernels.plane_sampling import PairTable, pair_table, sample_plane_pairs
from darenerf_plugin.kernels.regularizers import total_variation
from darenerf_plugin.planes.base import PlaneParam, PlaneParamConfig, Window, resample_plane
from darenerf_plugin.planes.dense import DensePlaneConfig, DensePlanes

# (width axis, height axis) of each spatial plane and the partner axis (HexPlane/TensoRF matMode / vecMode)
PLANE_AXES = ((0, 1), (0, 2), (1, 2))
PARTNER_AXES = (2, 1, 0)
GROUPS = ("density", "app")


def plane_choices() -> Any:
    """Every registered plane parameterisation (``darenerf.planes``) as a subcommand of the command line:
    ``model.field.planes:dense``, ``model.field.planes:dare``, and any a plugin registers. Read when the CLI is
    built, so a plugin's plane type is a choice as soon as it is installed."""
    from darenerf_plugin import registry  # lazy: the registry imports plugins, which import this module

    return registry.subcommand_choices("darenerf.planes", PlaneParamConfig)


@dataclasses.dataclass
class PlaneFieldConfig(FieldConfig):
    """Paired-plane field: HexPlane on dynamic scenes, TensoRF VM on static ones."""

    planes: Annotated[PlaneParamConfig, tyro.conf.arg(constructor_factory=plane_choices)] = dataclasses.field(
        default_factory=DensePlaneConfig)
    """How the 2-D planes are stored: the dense grid (HexPlane / TensoRF) or DTCWT coefficients (DaReNeRF). On
    the command line a subcommand, ``model.field.planes:dense`` or ``model.field.planes:dare``; its flags
    (``--model.field.planes.levels 2``) select the method's own type without it."""
    density_components: tuple[int, int, int] = (24, 24, 24)
    """Density components R^sigma per pair (HexPlane D-NeRF / supplementary E: 24; TensoRF VM-192: 16)."""
    app_components: tuple[int, int, int] = (48, 48, 48)
    """Appearance components R^c per pair (48 for HexPlane and VM-192; VM-96 uses (48, 12, 12))."""
    app_dim: int = 27
    """Output width of the appearance basis V^RF (the colour MLP's feature input)."""
    density_basis: Literal["learned", "sum"] = "learned"
    """Density from the fused features: learned per-component weights initialised to 1 (HexPlane_Slim) or a plain
    sum (TensoRF)."""
    density_activation: Literal["softplus", "relu"] = "softplus"
    """softplus(feature + shift) (TensoRF, HexPlane D-NeRF) or relu (HexPlane Plenoptic, TensoRF LLFF)."""
    density_shift: float = -10.0
    """Shift added before the softplus (TensoRF / HexPlane: -10, so empty space starts near zero density)."""
    init_scale: float = 0.1
    """Initial planes are init_scale * N(0, 1) + init_shift (TensoRF and HexPlane_Slim: 0.1, 0)."""
    init_shift: float = 0.0
    """See init_scale."""
    static_init: bool = False
    """Dynamic scenes: start the field static, as K-Planes does (Fridovich-Keil et al. 2023, its time planes
    initialised to 1): the ZT / YT / XT planes start at 1 and the spatial planes at init_scale^2 * N(0, 1) (+
    init_shift), so the fused features P_k Q_k start at the texels with the spread of the random init (the product
    of two init_scale * N(0, 1) draws; 1.5x it between texels, where interpolation no longer shrinks a random time
    plane) but equal at every time, and the field varies in time only where the gradients make it. False: every
    plane random (HexPlane, DaReNeRF), each time slice starting from its own field. On a wide 5-camera video rig it
    lowered both methods by 5 dB (BENCHMARKS.md, "The sparse-rig trap: more suspects, and when it is set")."""
    tv_spatial: float = 0.0
    """TV weight on the spatial planes (density and appearance; supplementary E.1: 1e-5 on Plenoptic)."""
    tv_temporal: float = 0.0
    """TV weight on the spatio-temporal planes (supplementary E.1: 2e-5) or, for static scenes, on the lines."""
    tv_time_axis_ratio: float = 2.0
    """Extra factor on the time-axis differences of spatio-temporal planes (HexPlane's TV_t_s_ratio = 2)."""
    tv_decay_with_lr: bool = True
    """Multiply the TV weights by the current learning-rate decay factor (HexPlane does)."""
    l1_density: float = 0.0
    """L1 weight on the density planes and partners (TensoRF: 8e-5 until the first occupancy update)."""
    l1_density_after_occupancy: float = 0.0
    """L1 weight after the first occupancy update (TensoRF: 4e-5)."""
    mlp: ColorMLPConfig = dataclasses.field(default_factory=ColorMLPConfig)
    """Colour MLP."""

    def problems(self) -> Iterator[tuple[str, str]]:
        """Negative loss weights reward roughness instead of penalising it."""
        for name in ("tv_spatial", "tv_temporal", "tv_time_axis_ratio", "l1_density", "l1_density_after_occupancy"):
            yield from at_least(name, getattr(self, name), 0.0)
        # a pair without components, or a zero-width appearance basis, leaves the field nothing to learn with
        for name in ("density_components", "app_components"):
            if min(getattr(self, name)) < 1:
                yield name, f"must be >= 1 per pair, got {' '.join(map(str, getattr(self, name)))}"
        yield from at_least("app_dim", self.app_dim, 1)


@dataclasses.dataclass
class PlaneFieldState:
    """Decoded planes of one step: ``planes[group][k]`` and ``partners[group][k]`` are (1, C, H, W)."""

    planes: dict[str, list[Tensor]]
    partners: dict[str, list[Tensor]]
    tables: dict[tuple[str, tuple[int, ...]], PairTable] = dataclasses.field(default_factory=dict)
    """Stacked row tables of the plane pairs, kept while no gradient is computed (a render samples the same planes
    in every chunk, and the early-stop march in every segment). Never filled under autograd: a table
    in the graph of one pass cannot be shared by the next pass's backward."""
    pass_tables: dict[tuple[str, tuple[int, ...]], PairTable] = dataclasses.field(default_factory=dict)
    """The same tables as leaves shared by the training passes of one step (:meth:`PlaneField.detach_state`): each
    pass's gradient accumulates in the table, and goes back through the stacking once, at the end of the step,
    instead of the planes being stacked and their gradient split again in every pass."""


@builds(PlaneFieldConfig)
class PlaneField(Field):
    config: PlaneFieldConfig

    def __init__(self, config: PlaneFieldConfig, context: FieldContext):
        super().__init__(config, context)
        self.dynamic = context.dynamic
        reso, time_reso = self._round(context.grid_reso, context.time_reso)
        comps = {"density": config.density_components, "app": config.app_components}
        init_2d, init_lines = [], []
        # the same draws either way (static_init rescales and replaces them), so the random stream is the same
        static = config.static_init and self.dynamic
        for g in GROUPS:
            for k in range(3):
                init = self._init_plane(comps[g][k], self._plane_hw(k, reso))
                init_2d.append((init - config.init_shift) * config.init_scale + config.init_shift if static else init)
        for g in GROUPS:
            for k in range(3):
                init = self._init_plane(comps[g][k], self._partner_hw(k, reso, time_reso))
                (init_2d if self.dynamic else init_lines).append(torch.ones_like(init) if static else init)
        self.planes: PlaneParam = config.planes.setup(init_planes=init_2d)
        # lines are 1-D signals: always dense (only used for static scenes)
        self.lines = DensePlanes(DensePlaneConfig(), init_lines) if init_lines else None
        self.register_buffer("reso", torch.tensor(reso, dtype=torch.long))
        self.register_buffer("time_reso", torch.tensor(time_reso, dtype=torch.long))
        if config.density_basis == "learned":
            self.density_weights = nn.ParameterList([nn.Parameter(torch.ones(c)) for c in config.density_components])
        else:
            self.density_weights = None
        self.app_basis = nn.Linear(sum(config.app_components), config.app_dim, bias=False)
        self.mlp = ColorMLP(config.mlp, config.app_dim)
        self.register_buffer("occupancy_updates", torch.tensor(0, dtype=torch.long))

    # ----------------------------------------------------------------------------------------------- shapes
    def _round(self, reso: tuple[int, int, int], time_reso: int) -> tuple[tuple[int, int, int], int]:
        r = tuple(self.config.planes.round_size(int(n)) for n in reso)
        t = self.config.planes.round_size(int(time_reso)) if self.dynamic else 1
        return r, t  # type: ignore[return-value]

    @staticmethod
    def _plane_hw(k: int, reso: tuple[int, ...]) -> tuple[int, int]:
        a, b = PLANE_AXES[k]
        return reso[b], reso[a]

    def _partner_hw(self, k: int, reso: tuple[int, ...], time_reso: int) -> tuple[int, int]:
        return reso[PARTNER_AXES[k]], (time_reso if self.dynamic else 1)

    def _init_plane(self, channels: int, hw: tuple[int, int]) -> Tensor:
        return self.config.init_scale * torch.randn(1, channels, *hw) + self.config.init_shift

    # ----------------------------------------------------------------------------------------------- state
    def prepare(self) -> PlaneFieldState:
        decoded = self.planes.planes()
        planes = {g: decoded[3 * i: 3 * i + 3] for i, g in enumerate(GROUPS)}
        if self.dynamic:
            partners = {g: decoded[6 + 3 * i: 9 + 3 * i] for i, g in enumerate(GROUPS)}
        else:
            assert self.lines is not None
            lines = self.lines.planes()
            partners = {g: lines[3 * i: 3 * i + 3] for i, g in enumerate(GROUPS)}
        return PlaneFieldState(planes, partners)

    def detach_state(self, state: PlaneFieldState) -> tuple[PlaneFieldState, list[tuple[Tensor, Tensor]]]:
        pairs: list[tuple[Tensor, Tensor]] = []

        def leaves(groups: dict[str, list[Tensor]]) -> dict[str, list[Tensor]]:
            out = {}
            for g, tensors in groups.items():
                out[g] = [t.detach().requires_grad_(t.requires_grad) for t in tensors]
                pairs.extend(zip(tensors, out[g]))
            return out

        shared = PlaneFieldState(leaves(state.planes), leaves(state.partners))
        for g in GROUPS:
            for idx in pair_batches(state.planes[g]):
                # stacked from the planes in the step's graph; the passes sample the leaf
                table = pair_table([state.planes[g][i] for i in idx], [state.partners[g][i] for i in idx])
                leaf = table.table.detach().requires_grad_(table.table.requires_grad)
                shared.pass_tables[(g, tuple(idx))] = dataclasses.replace(table, table=leaf)
                pairs.append((table.table, leaf))
        return shared, pairs

    def _fused(self, state: PlaneFieldState, group: str, x: Tensor, t: Tensor | None) -> list[Tensor]:
        """f_k = P_k(u_k) * Q_k(v_k, t) for k = 1..3, each (P, R_k)."""
        # columns 0-2: x, y, z; column 3: time (dynamic) or 0 (a TensoRF line is a width-1 plane)
        tcol = t if (self.dynamic and t is not None) else x.new_zeros(x.shape[0], 1)
        points = torch.cat([x, tcol], dim=-1)
        partner_axes = [(3, v) for v in PARTNER_AXES]
        grad = torch.is_grad_enabled()
        return _sample_pairs(state.planes[group], state.partners[group], points, list(PLANE_AXES), partner_axes,
                             None if grad else state.tables, group, state.pass_tables if grad else None)

    def time_knots(self) -> int:
        # the ZT / YT / XT planes are sampled with align_corners=True: node i of T sits at t = -1 + 2 i / (T - 1)
        return int(self.time_reso) if self.dynamic else 1

    def density(self, state: PlaneFieldState, x: Tensor, t: Tensor | None) -> Tensor:
        fused = self._fused(state, "density", x, t)
        if self.density_weights is not None:
            raw = sum(f @ w for f, w in zip(fused, self.density_weights))
        else:
            raw = sum(f.sum(-1) for f in fused)
        if self.config.density_activation == "softplus":
            return F.softplus(raw + self.config.density_shift)
        return F.relu(raw)

    def color(self, state: PlaneFieldState, x: Tensor, t: Tensor | None, d: Tensor) -> Tensor:
        feat = self.app_basis(torch.cat(self._fused(state, "app", x, t), dim=-1))
        return self.mlp(feat, d)

    # ----------------------------------------------------------------------------------------------- training
    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        lowpass, highpass = self.planes.lowpass_parameters(), self.planes.highpass_parameters()
        band_ids = {id(p) for p in lowpass + highpass}
        grid = [p for p in self.planes.parameters() if id(p) not in band_ids]
        grid += list(self.lines.parameters()) if self.lines is not None else []
        net = list(self.app_basis.parameters()) + list(self.mlp.parameters())
        if self.density_weights is not None:
            net += list(self.density_weights)
        return {"grid": grid, "grid_lowpass": lowpass, "grid_highpass": highpass, "net": net}

    def components(self) -> list[tuple[str, str, str]]:
        if self.dynamic:
            why = (f"scene has times ({self.context.num_times} distinct in [0, 1]): spatio-temporal planes "
                   "XY.ZT, XZ.YT, YZ.XT")
        else:
            why = "static scene (no times): no time planes; plane x line pairs (TensoRF VM)"
        planes = self.config.planes
        out = [("field", registered_name(self.config), why),
               ("planes", registered_name(planes), planes.describe())]
        if self.config.static_init and self.dynamic:
            out.append(("initial field", "static: time planes 1", "varies in time only where trained to (K-Planes)"))
        return out

    def losses(self, state: PlaneFieldState, scale: float) -> dict[str, Tensor]:
        cfg = self.config
        out: dict[str, Tensor] = {}
        tv_scale = scale if cfg.tv_decay_with_lr else 1.0
        if cfg.tv_spatial > 0:
            # the weight goes into each term (the kernel weights value and gradient in one pass) rather than onto
            # the sum, where the backward would scale every map's gradient again
            w = cfg.tv_spatial * tv_scale
            out["tv_spatial"] = sum(
                total_variation(m, weight=w) for i, g in enumerate(GROUPS) for k, p in enumerate(state.planes[g])
                for m in self.planes.tv_maps(3 * i + k, p))
        if cfg.tv_temporal > 0:
            # spatio-temporal planes follow the 2-D planes in the parameterisation; a static scene's lines are
            # always dense
            maps = ((lambda j, q: self.planes.tv_maps(6 + j, q)) if self.dynamic else (lambda j, q: [q]))
            w = cfg.tv_temporal * tv_scale
            out["tv_temporal"] = sum(
                total_variation(m, cfg.tv_time_axis_ratio, w) for i, g in enumerate(GROUPS)
                for k, q in enumerate(state.partners[g]) for m in maps(3 * i + k, q))
        l1 = cfg.l1_density if int(self.occupancy_updates) == 0 else cfg.l1_density_after_occupancy
        if l1 > 0:
            out["l1_density"] = l1 * sum(
                p.abs().mean() for p in state.planes["density"] + state.partners["density"])
        out.update(self.planes.losses())
        return out

    def on_occupancy_update(self, count: int) -> None:
        self.occupancy_updates.fill_(count)

    @torch.no_grad()
    def resample(self, reso: tuple[int, int, int], time_reso: int, crop: Tensor | None = None) -> bool:
        reso, time_reso = self._round(reso, time_reso)
        if crop is None and tuple(self.reso.tolist()) == reso and int(self.time_reso) == time_reso:
            return False
        lo = crop[0].tolist() if crop is not None else [-1.0] * 3
        hi = crop[1].tolist() if crop is not None else [1.0] * 3
        state = self.prepare()
        axes = lambda n, i: torch.linspace(lo[i], hi[i], n)  # noqa: E731
        new_2d, new_lines = [], []
        win_2d: list[Window] = []
        win_lines: list[Window] = []
        for g in GROUPS:
            for k, (a, b) in enumerate(PLANE_AXES):
                new_2d.append(resample_plane(state.planes[g][k], axes(reso[a], a), axes(reso[b], b)))
                win_2d.append(((lo[a], hi[a]), (lo[b], hi[b])))
        for g in GROUPS:
            for k, v in enumerate(PARTNER_AXES):
                tx = torch.linspace(-1, 1, time_reso) if self.dynamic else torch.zeros(1)
                new = resample_plane(state.partners[g][k], tx, axes(reso[v], v))
                (new_2d if self.dynamic else new_lines).append(new)
                time_window = (-1.0, 1.0) if self.dynamic else (0.0, 0.0)
                (win_2d if self.dynamic else win_lines).append((time_window, (lo[v], hi[v])))
        self.planes.set_planes(new_2d, win_2d)
        if self.lines is not None:
            self.lines.set_planes(new_lines, win_lines)
        self.reso.copy_(torch.tensor(reso))
        self.time_reso.fill_(time_reso)
        return True

    def stats(self) -> dict[str, float]:
        return self.planes.stats()


def pair_batches(planes: list[Tensor]) -> list[list[int]]:
    """The pairs sampled together, by index: those whose planes have equal channel counts."""
    by_c: dict[int, list[int]] = {}
    for i, p in enumerate(planes):
        by_c.setdefault(p.shape[1], []).append(i)
    return list(by_c.values())


def _sample_pairs(planes: list[Tensor], partners: list[Tensor], points: Tensor, axes_p: list[tuple[int, int]],
                  axes_q: list[tuple[int, int]], cache: dict | None = None, group: str = "",
                  given: dict | None = None) -> list[Tensor]:
    """f_k = P_k * Q_k for each pair, batching pairs with equal channel counts into one fused call. ``cache``: where
    to keep each batch's stacked table (under ``(group, pair indices)``) for the next call; None: build it per
    call. ``given``: tables already stacked (under the same keys), used as they are."""
    out: list[Tensor | None] = [None] * len(planes)
    for idx in pair_batches(planes):
        # unbind, not res[j]: indexing K times would make autograd zero-fill and add K full-size gradients
        pa, pb = [planes[i] for i in idx], [partners[i] for i in idx]
        table = given.get((group, tuple(idx))) if given is not None else None
        if table is None and cache is not None:
            table = cache.get((group, tuple(idx)))
            if table is None:
                table = cache[(group, tuple(idx))] = pair_table(pa, pb)
        res = sample_plane_pairs(pa, pb, points, [axes_p[i] for i in idx], [axes_q[i] for i in idx],
                                 table=table).unbind(0)
        for j, i in enumerate(idx):
            out[i] = res[j]
    return out  # type: ignore[return-value]
