"""Config / implementation pairs (the nerfstudio pattern, without its ``_target`` dataclass field).

Every buildable object comes as a typed dataclass ``XConfig`` plus the class ``X`` it builds. The class is bound to
its config with the :func:`builds` decorator, so the config can be declared first and the class after it in the same
module, with no ``default_factory=lambda: X`` forward reference and no ``_target`` field that tyro and the JSON
serialiser would have to skip. ``XConfig().setup(**runtime)`` returns ``X(config, **runtime)``.

Each field carries a docstring on the line below it: tyro turns those into ``--help`` text.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

T = TypeVar("T")


@dataclasses.dataclass
class InstantiateConfig:
    """Base class of every config that builds an object."""

    # Bound by @builds; a ClassVar so that it is neither a dataclass field nor a CLI flag nor serialised.
    _target: ClassVar[Callable[..., Any] | None] = None

    def inert_fields(self) -> tuple[str, ...]:
        """Fields whose value changes nothing given the others (e.g. a mask weight without masks). Comparisons of
        configs by their results (the report's reuse of a finished variant) leave them out."""
        return ()

    def setup(self, **kwargs: Any) -> Any:
        """Build the configured object: ``target(self, **kwargs)``."""
        target = type(self).__dict__.get("_target") or type(self)._target
        if target is None:
            raise TypeError(f"{type(self).__name__} is not bound to a class; decorate the class with @builds")
        return target(self, **kwargs)


def builds(config_cls: type[InstantiateConfig]) -> Callable[[type[T]], type[T]]:
    """Class decorator: ``config_cls().setup(**kw)`` will construct the decorated class."""

    def bind(cls: type[T]) -> type[T]:
        config_cls._target = cls
        return cls

    return bind
