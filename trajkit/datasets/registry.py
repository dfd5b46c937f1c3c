"""The reader registry: one module per raw dataset format registers a `DatasetReader` under the name a pipeline
spec gives as `reader = "..."`. Adding a dataset means adding its module here in trajkit/datasets/ and its spec in
pipelines/; every module of this package is imported on first look-up, so nothing else needs to change."""

from __future__ import annotations

import importlib
import pkgutil
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from trajkit.core.registry import Registry

_NOT_READERS = {"registry", "pipeline", "geometry", "samples", "vci"}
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
    scene_word: ClassVar[str] = "scenes"
    """What the format calls a scene (SDD: "videos"), in its spec's [pipeline] list and the metadata's
    `dropped.missing_<word>`."""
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


def _reader_modules() -> list[str]:
    """Every module of this package that may hold a reader (each registers itself on import)."""
    pkg = importlib.import_module("trajkit.datasets")
    return [f"trajkit.datasets.{i.name}" for i in pkgutil.iter_modules(pkg.__path__) if i.name not in _NOT_READERS]


_READERS: Registry[type[DatasetReader]] = Registry("reader", _reader_modules)
register_reader = _READERS.register
"""Class decorator: register a DatasetReader under the name specs give as `reader = "..."`."""


def reader_names() -> list[str]:
    """Registered reader names."""
    return _READERS.names()


def get_reader(name: str, source: str = "spec") -> DatasetReader:
    """A new instance of the reader registered as `name`; an unknown one is an error naming `source`."""
    return _READERS.get(name, source)()
