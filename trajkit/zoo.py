"""The model registry: models found by name (`zoo.get("red")`), after torchvision's model registry."""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from trajkit.errors import TrajkitError
from trajkit.models.base import TrajectoryModel

M = TypeVar("M", bound=type[TrajectoryModel])
_REGISTRY: dict[str, type[TrajectoryModel]] = {}


def register(name: str) -> Callable[[M], M]:
    """Class decorator: register a TrajectoryModel subclass under `name`."""

    def deco(cls: M) -> M:
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"model name {name!r} registered twice")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def _load_builtin() -> None:
    """Import the built-in model modules so that they register themselves."""
    import importlib
    import pkgutil

    import trajkit.models as pkg

    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name != "base":
            importlib.import_module(f"trajkit.models.{info.name}")


def names() -> list[str]:
    """Registered model names, in registration order."""
    _load_builtin()
    return list(_REGISTRY)


def get(name: str) -> type[TrajectoryModel]:
    """The model class registered as `name`; an unknown name is an error listing the known ones."""
    _load_builtin()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise TrajkitError(f"unknown model {name!r}; known: {', '.join(_REGISTRY) or '(none)'}") from None
