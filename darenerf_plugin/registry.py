"""The plugin registry: methods, dataparsers and the components methods are assembled from.

Everything is registered through Python entry points; this package registers its own parts exactly the way a
third-party package would (see ``[project.entry-points.*]`` in pyproject.toml). Groups:

========================  =====================================================================
``darenerf.methods``      a :class:`MethodSpecification` (name = CLI subcommand of darenerf-train)
``darenerf.dataparsers``  a :class:`DataParserSpecification`
``darenerf.fields``       a field config class (e.g. the paired-plane field of HexPlane/TensoRF)
``darenerf.planes``       a plane-parameterisation config class (dense grid, DTCWT coefficients)
``darenerf.models``       a model config class
``darenerf.datamanagers`` a datamanager config class
``darenerf.samplers``     a pixel-sampler config class (uniform, ISG/IST hierarchical)
========================  =====================================================================

Entry points are listed from package metadata without importing anything; a plugin is imported only when its
name is asked for (or when a full listing is requested). A plugin that fails to import produces one warning naming
it and is skipped, so one broken package never breaks the CLI for the others (nerfstudio's eager loading does).
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from importlib import metadata
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from darenerf_plugin.data.scene import SceneInfo
    from darenerf_plugin.engine.train_config import TrainConfig

METHOD_GROUP = "darenerf.methods"
DATAPARSER_GROUP = "darenerf.dataparsers"
COMPONENT_GROUPS = (
    "darenerf.fields",
    "darenerf.planes",
    "darenerf.models",
    "darenerf.datamanagers",
    "darenerf.samplers",
    "darenerf.dataparsers",
)


class PluginWarning(UserWarning):
    """A registered plugin could not be loaded; it is skipped."""


@dataclasses.dataclass(frozen=True)
class MethodSpecification:
    """What a method plugin registers in ``darenerf.methods``.

    Attributes:
        make_config: ``(preset, scene) -> TrainConfig``; builds the method's full config for a preset name
            (``"quick"`` or ``"paper"``) and the properties of the scene about to be trained, so that presets can
            follow the dataset family (the paper's settings differ per family) and the method can choose its
            field from the data (time planes only for dynamic scenes).
        description: one line for ``darenerf-list`` and ``--help``.
        scene_kinds: which scenes the method serves: ``"static"``, ``"dynamic"`` or both.
        alternatives: for a scene kind the method does not serve, the method that does (used in the error).
    """

    make_config: Callable[[str, "SceneInfo"], "TrainConfig"]
    description: str
    scene_kinds: tuple[str, ...] = ("static", "dynamic")
    alternatives: Mapping[str, str] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class DataParserSpecification:
    """What a dataparser plugin registers in ``darenerf.dataparsers``.

    Attributes:
        config: the dataparser config class (``config(data=path).setup()`` builds the parser).
        description: one line for ``darenerf-list``.
        detect: ``(folder) -> bool``; True when the folder's *contents* are in this format. Used to pick the
            parser when none is named. Never decides from the folder's name.
        priority: detection order, higher first (a Plenoptic folder also holds a poses_bounds.npy, so the video
            parser must be asked before the LLFF one).
        near_miss: optional ``(folder) -> str | None``, asked only when no detector accepts the folder: what the
            folder has of this format and the file it lacks (e.g. "camNN.mp4 videos but no poses_bounds.npy"), so
            that the error says which file is missing rather than only that no format matched.
    """

    config: type
    description: str
    detect: Callable[[Any], bool]
    priority: int = 0
    near_miss: Callable[[Any], str | None] | None = None


@functools.lru_cache(maxsize=None)
def _entry_points(group: str) -> dict[str, metadata.EntryPoint]:
    """Entry points of a group (cached: scanning package metadata costs milliseconds per call)."""
    eps = {}
    for ep in metadata.entry_points(group=group):
        eps.setdefault(ep.name, ep)  # first distribution on sys.path wins, as import does
    return eps


_WARNED: set[tuple[str, str]] = set()


@functools.lru_cache(maxsize=None)
def _load(group: str, name: str) -> Any:
    ep = _entry_points(group).get(name)
    if ep is None:
        return None
    try:
        return ep.load()
    except Exception as exc:  # a plugin's import error must not break the CLI
        key = (group, name)
        if key not in _WARNED:
            _WARNED.add(key)
            warnings.warn(
                f"plugin {name!r} ({group} = {ep.value}) failed to load and is skipped: "
                f"{type(exc).__name__}: {exc}",
                PluginWarning,
                stacklevel=2,
            )
        return None


def names(group: str) -> list[str]:
    """Registered names in ``group`` (from metadata; nothing is imported)."""
    return sorted(_entry_points(group))


def get(group: str, name: str) -> Any | None:
    """Load one registered object (``None`` if unknown or broken; broken ones warn once)."""
    return _load(group, name)


def load_all(group: str) -> dict[str, Any]:
    """Load every entry of ``group``; broken plugins warn and are left out."""
    out = {}
    for name in names(group):
        obj = _load(group, name)
        if obj is not None:
            out[name] = obj
    return out


def subcommand_choices(group: str, base: type) -> Any:
    """Every registered config class of ``group`` that subclasses ``base``, as a union of tyro subcommands named
    by their entry points (``base`` itself when none loads). Used as a field's ``constructor_factory``, so it is
    read when the CLI is built and a plugin's class is a choice as soon as it is installed."""
    from typing import Annotated, Union

    import tyro

    options = [Annotated[cls, tyro.conf.subcommand(name)] for name, cls in load_all(group).items()
               if isinstance(cls, type) and issubclass(cls, base)]
    return Union[tuple(options)] if options else base


def methods() -> dict[str, MethodSpecification]:
    """All loadable methods, keyed by name."""
    return {k: v for k, v in load_all(METHOD_GROUP).items() if _check_type(METHOD_GROUP, k, v, MethodSpecification)}


def method(name: str) -> MethodSpecification | None:
    spec = get(METHOD_GROUP, name)
    return spec if spec is not None and _check_type(METHOD_GROUP, name, spec, MethodSpecification) else None


def dataparsers() -> dict[str, DataParserSpecification]:
    """All loadable dataparsers, keyed by name."""
    return {
        k: v
        for k, v in load_all(DATAPARSER_GROUP).items()
        if _check_type(DATAPARSER_GROUP, k, v, DataParserSpecification)
    }


def _check_type(group: str, name: str, obj: Any, expected: type) -> bool:
    if isinstance(obj, expected):
        return True
    key = (group, name)
    if key not in _WARNED:
        _WARNED.add(key)
        warnings.warn(
            f"plugin {name!r} in {group} is a {type(obj).__name__}, not a {expected.__name__}; skipped",
            PluginWarning,
            stacklevel=3,
        )
    return False


def _component_config(obj: Any) -> type | None:
    if isinstance(obj, DataParserSpecification):
        return obj.config
    if isinstance(obj, type):
        return obj
    return None


def component_class(qualified: str) -> type | None:
    """The config class registered as ``"<group>/<name>"`` (e.g. ``"planes/dare"``); used to load saved configs."""
    group, _, name = qualified.partition("/")
    full = f"darenerf.{group}"
    if full not in COMPONENT_GROUPS or not name:
        return None
    return _component_config(get(full, name))


def component_name_of(cls: type) -> str | None:
    """``"<group>/<name>"`` of a registered component config class, or None if it is not registered."""
    for group in COMPONENT_GROUPS:
        for name in names(group):
            ep = _entry_points(group)[name]
            # cheap pre-filter on the entry point's attribute name before importing anything
            attr = ep.value.rpartition(":")[2].rpartition(".")[2]
            if group != DATAPARSER_GROUP and attr != cls.__name__:
                continue
            if _component_config(get(group, name)) is cls:
                return f"{group.removeprefix('darenerf.')}/{name}"
    return None


def describe(obj: Any) -> str:
    """One-line description of a registered object."""
    if isinstance(obj, (MethodSpecification, DataParserSpecification)):
        return obj.description
    doc = (getattr(obj, "__doc__", None) or "").strip()
    return doc.splitlines()[0] if doc else ""

