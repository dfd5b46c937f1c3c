"""Classes found by name (the model zoo, the dataset readers), after torchvision's model registry: a class
decorator registers, a look-up imports the modules that register themselves first."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from typing import Generic, TypeVar

from trajkit.core.errors import TrajkitError

C = TypeVar("C", bound=type)


class Registry(Generic[C]):
    """Named classes of one kind (`what`, e.g. "model"); `modules()` names the modules to import before a look-up
    (by importlib, not an import statement: those modules import the registry, not the other way round)."""

    def __init__(self, what: str, modules: Callable[[], Iterable[str]]):
        self.what, self._modules, self._classes = what, modules, {}

    def register(self, name: str) -> Callable[[C], C]:
        """Class decorator: register a class under `name` (set as its `name` attribute)."""

        def deco(cls: C) -> C:
            if name in self._classes and self._classes[name] is not cls:
                raise ValueError(f"{self.what} name {name!r} registered twice")
            cls.name = name
            self._classes[name] = cls
            return cls

        return deco

    def _load(self) -> None:
        for mod in self._modules():
            importlib.import_module(mod)

    def names(self) -> list[str]:
        """Registered names, in registration order."""
        self._load()
        return list(self._classes)

    def get(self, name: str, source: str | None = None) -> C:
        """The class registered as `name`; an unknown name is an error naming `source` and listing the known ones."""
        self._load()
        try:
            return self._classes[name]
        except KeyError:
            where = f"{source}: " if source else ""
            known = ", ".join(self._classes) or "(none)"
            raise TrajkitError(f"{where}unknown {self.what} {name!r}; known: {known}") from None
