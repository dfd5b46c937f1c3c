"""The model registry: models found by name (`zoo.get("red")`), after torchvision's model registry."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from trajkit.core import resources
from trajkit.core.errors import TrajkitError
from trajkit.core.io import read_toml
from trajkit.core.registry import Registry
from trajkit.models.base import TrajectoryModel, check_config, read_model_meta
from trajkit.models.training import TrainConfig

BUILTIN = ("ctrv", "red", "response_rnn", "social_lstm")
"""The built-in model modules of trajkit.models, imported on first look-up so that they register themselves."""

_MODELS: Registry[type[TrajectoryModel]] = Registry("model", lambda: (f"trajkit.models.{m}" for m in BUILTIN))
M = TypeVar("M", bound=type[TrajectoryModel])


def register(name: str) -> Callable[[M], M]:
    """Class decorator: register a TrajectoryModel subclass under a name (`@registry.register("red")`); a class
    that does not declare `generative` (True or False: TrajectoryModel's docs) is refused, so that evaluation
    knows whether to score draws or the one prediction."""
    add = _MODELS.register(name)

    def deco(cls: M) -> M:
        if not isinstance(getattr(cls, "generative", None), bool):
            raise TypeError(f"model {name!r} ({cls.__qualname__}) must declare generative: ClassVar[bool] "
                            "(True: a sampler; False: deterministic, scored on its one prediction)")
        add(cls)
        return cls

    return deco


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


def base_of(name: str) -> str | None:
    """The zoo model a variant is built on (its config's `base`), or None for one of the paper's rows."""
    base = read_toml(config_path(name), "config file").get("base")
    return base if isinstance(base, str) else None


TABLE_ORDER = ("ctrv", "red", "rrnn_vel", "rrnn_pos", "slstm")
"""The order of the paper's rows in trajkit's tables (any other row without a `base` follows, by name)."""


def paper_then_variants() -> list[str]:
    """Every registered name: the paper's rows (configs without a `base`) in TABLE_ORDER, then the labelled
    variants, grouped by the paper row they derive from and by name (the order of `trajkit bench --models all`);
    independent of import order."""
    kinds = {n: base_of(n) for n in names()}

    def root(n: str) -> str:
        while kinds.get(n) is not None:
            n = kinds[n]  # type: ignore[assignment]
        return n

    def rank(n: str) -> tuple[int, str]:
        r = root(n)
        return (TABLE_ORDER.index(r) if r in TABLE_ORDER else len(TABLE_ORDER), r)

    paper = sorted((n for n in kinds if kinds[n] is None), key=rank)
    variants = sorted((n for n in kinds if kinds[n] is not None), key=lambda n: (*rank(n), n))
    return paper + variants


def load(directory: str | Path, expect_name: str | None = None) -> TrajectoryModel:
    """Load the trained model in `directory`, whichever registered model wrote it (or refuse one not `expect_name`)."""
    meta = read_model_meta(directory, expect_name=expect_name)
    return get(meta["name"]).load(directory)
