"""The reader registry: one module per raw dataset format registers a `DatasetReader` under the name a pipeline
spec gives as `reader = "..."`. Adding a dataset means adding its module here in trajkit/datasets/ and its spec in
pipelines/; every module of this package is imported on first look-up, so nothing else needs to change."""

from __future__ import annotations

import hashlib
import importlib
import pkgutil
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from trajkit.core.errors import TrajkitError
from trajkit.core.registry import Registry


def read_bytes(path: Path) -> bytes:
    """A raw input file's bytes; a missing or unreadable one is an error naming it."""
    if not path.is_file():
        raise TrajkitError(f"{path}: no such file")
    try:
        return path.read_bytes()
    except OSError as e:
        raise TrajkitError(f"{path}: cannot read ({e.strerror or e})") from None


@dataclass
class SourceFile:
    """Provenance of one raw input file: path (relative to the dataset root), size and sha256."""

    path: str
    sha256: str
    bytes: int

    @classmethod
    def of(cls, path: Path, raw: bytes, root: Path | None, sha256: str | None = None) -> SourceFile:
        """The record of `path` (whose bytes are `raw`) under `root`; `sha256` when already computed."""
        rel = str(path.relative_to(root)) if root is not None and path.is_relative_to(root) else str(path)
        return cls(path=rel, sha256=sha256 or hashlib.sha256(raw).hexdigest(), bytes=len(raw))

    def record(self) -> dict[str, Any]:
        """JSON-able record for the table metadata."""
        return {"path": self.path, "sha256": self.sha256, "bytes": self.bytes}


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
    takes_stages: ClassVar[bool] = False
    """Whether `read` takes `stages=` (the spec's StageSettings): a reader of continuous-time annotation (UCY
    splines) then samples it at the table's grid instead of at its source rate. Readers of samples need not."""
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
        `spec_path`, against which relative paths in it are resolved and which errors name). A reader with
        `takes_stages` also receives the spec's stage settings as `stages=`."""

    def summary(self, meta: dict[str, Any]) -> list[str]:
        """Lines `trajkit run` prints after writing a table of this reader (default: none)."""
        return []


def _reader_modules() -> list[str]:
    """Every module of this package: those that hold a reader register it on import (the others register nothing,
    so a helper module needs no listing anywhere)."""
    pkg = importlib.import_module("trajkit.datasets")
    return [f"trajkit.datasets.{i.name}" for i in pkgutil.iter_modules(pkg.__path__)]


_READERS: Registry[type[DatasetReader]] = Registry("reader", _reader_modules)
register_reader = _READERS.register
"""Class decorator: register a DatasetReader under the name specs give as `reader = "..."`."""


def get_reader(name: str, source: str = "spec") -> DatasetReader:
    """A new instance of the reader registered as `name`; an unknown one is an error naming `source`."""
    return _READERS.get(name, source)()
