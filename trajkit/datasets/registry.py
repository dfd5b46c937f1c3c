"""The reader registry: one module per raw dataset format registers a `DatasetReader` under the name a pipeline
spec gives as `reader = "..."`. Adding a dataset means adding its module here in trajkit/datasets/ and its spec in
pipelines/; every module of this package is imported on first look-up, so nothing else needs to change."""

from __future__ import annotations

import importlib
import pkgutil
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from trajkit.core.errors import TrajkitError

R = TypeVar("R", bound=type["DatasetReader"])
_READERS: dict[str, type[DatasetReader]] = {}
_NOT_READERS = {"registry", "pipeline", "geometry", "samples"}
"""Modules of trajkit.datasets that hold no reader (skipped by the discovery import)."""


@dataclass
class ReadResult:
    """What a reader hands to the shared stages: world-frame tracks per scene (stages.TRACK_COLUMNS) and the
    reader's provenance records for the table metadata (sources, transforms, counts)."""

    tracks: list[Any]
    meta: dict[str, Any] = field(default_factory=dict)


class DatasetReader(ABC):
    """One raw format. `sections` maps the spec's TOML tables this reader owns to their typed settings classes
    (checked by trajkit.core.config); `read` turns the chosen scenes under a root into world-frame tracks."""

    name: ClassVar[str]
    dataset: ClassVar[str]
    """The `dataset` column of the tables it writes."""
    sections: ClassVar[dict[str, type]] = {}
    options: ClassVar[tuple[str, ...]] = ()
    """Command-line options (`trajkit run --on-bad-line ...`) the reader takes as overrides of its [reader] table."""

    @abstractmethod
    def scenes(self, root: Path) -> list[str]:
        """Every scene present under `root`, sorted."""

    @abstractmethod
    def scene_path(self, root: Path, scene: str) -> Path:
        """The raw file of `scene` under `root` (an error for a malformed scene name)."""

    @abstractmethod
    def read(self, root: Path, scenes: list[str], settings: dict[str, Any], spec_path: Path) -> ReadResult:
        """World-frame tracks of `scenes` (all present) with the typed `settings` of `sections` (from the spec at
        `spec_path`, against which relative paths in it are resolved and which errors name)."""

    def summary(self, meta: dict[str, Any]) -> list[str]:
        """Lines `trajkit run` prints after writing a table of this reader (default: none)."""
        return []


def register_reader(name: str) -> Callable[[R], R]:
    """Class decorator: register a DatasetReader under `name`."""

    def deco(cls: R) -> R:
        if name in _READERS and _READERS[name] is not cls:
            raise ValueError(f"reader name {name!r} registered twice")
        cls.name = name
        _READERS[name] = cls
        return cls

    return deco


def _load_builtin() -> None:
    """Import every reader module of this package (each registers itself)."""
    pkg = importlib.import_module("trajkit.datasets")
    for info in pkgutil.iter_modules(pkg.__path__):
        if info.name not in _NOT_READERS:
            importlib.import_module(f"trajkit.datasets.{info.name}")


def reader_names() -> list[str]:
    """Registered reader names, sorted."""
    _load_builtin()
    return sorted(_READERS)


def get_reader(name: str, source: str = "spec") -> DatasetReader:
    """A new instance of the reader registered as `name`; an unknown one is an error naming `source`."""
    _load_builtin()
    try:
        return _READERS[name]()
    except KeyError:
        raise TrajkitError(f"{source}: unknown reader {name!r}; known: {', '.join(sorted(_READERS))}") from None
