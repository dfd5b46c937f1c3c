"""The model registry: models found by name (`zoo.get("red")`), after torchvision's model registry."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trajkit.core import resources
from trajkit.core.errors import TrajkitError
from trajkit.core.io import read_toml
from trajkit.core.registry import Registry
from trajkit.models.base import TrajectoryModel, check_config, read_model_meta
from trajkit.models.training import TrainConfig

BUILTIN = ("ctrv", "red", "response_rnn", "social_lstm")
"""The built-in model modules of trajkit.models, imported on first look-up so that they register themselves."""

_MODELS: Registry[type[TrajectoryModel]] = Registry("model", lambda: (f"trajkit.models.{m}" for m in BUILTIN))
register = _MODELS.register
"""Class decorator: register a TrajectoryModel subclass under a name (`@registry.register("red")`)."""
names = _MODELS.names
"""Registered model names, in registration order."""


def get(name: str) -> type[TrajectoryModel]:
    """The model class registered as `name`; an unknown name is an error listing the known ones."""
    return _MODELS.get(name)


CONFIG_SECTIONS = ("model", "train", "quick")


def config_path(name: str) -> Path:
    """Path of the packaged zoo config of model `name` (zoo/<name>.toml, installed as trajkit.zoo); an error when
    it is missing."""
    return resources.packaged("zoo", name)


def card_path(name: str) -> Path:
    """Path of the packaged model card of model `name` (zoo/<name>.md)."""
    return resources.packaged("zoo", name, ".md")


def load_config(name: str, path: str | Path | None = None, _seen: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
    """The config of model `name`: sections [model] (hyper-parameters), [train] (TrainConfig) and [quick] (bench
    --quick overrides of [train]), read from `path` or the packaged zoo/<name>.toml (an error when missing). A
    variant's file says `base = "<model>"` and gives only the keys it changes."""
    cls = get(name)
    p = Path(path) if path is not None else config_path(name)
    raw = read_toml(p, "config file")
    base = raw.pop("base", None)
    if base is not None:  # a variant: the sections of another zoo config, with this file's keys on top
        if not isinstance(base, str) or base == name or base in _seen:
            raise TrajkitError(f"{p}: 'base' must name another zoo model, not itself or a cycle, got {base!r}")
        parent = load_config(base, _seen=(*_seen, name))
        for sec, table in raw.items():
            if isinstance(table, dict) and sec in parent:
                raw[sec] = {**parent[sec], **table}
        raw = {**parent, **raw}
    unknown = sorted(set(raw) - set(CONFIG_SECTIONS))
    if unknown:
        raise TrajkitError(f"{p}: unknown section(s) {unknown}; known: {', '.join(CONFIG_SECTIONS)}")
    sections = {s: raw.get(s, {}) for s in CONFIG_SECTIONS}
    for s, v in sections.items():
        if not isinstance(v, dict):
            raise TrajkitError(f"{p}: [{s}] must be a table, got {v!r}")
    check_config(name, cls.default_config, sections["model"], str(p), "model", cls.config_types)  # typed
    for s in ("train", "quick"):
        TrainConfig.from_dict(sections[s], str(p), s)
    return {s: dict(v) for s, v in sections.items()}


def load(directory: str | Path, expect_name: str | None = None) -> TrajectoryModel:
    """Load the trained model in `directory`, whichever registered model wrote it (or refuse one not `expect_name`)."""
    meta = read_model_meta(directory, expect_name=expect_name)
    return get(meta["name"]).load(directory)
