"""The model registry: models found by name (`zoo.get("red")`), after torchvision's model registry."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from trajkit.errors import TrajkitError
from trajkit.io import read_toml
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


ZOO_DIR = Path(__file__).resolve().parent.parent / "zoo"
"""The top-level zoo/ folder: one `<name>.toml` config (and `<name>.md` model card) per registered model."""
CONFIG_SECTIONS = ("model", "train", "quick")


def config_path(name: str) -> Path:
    """Path of the zoo config of model `name` (zoo/<name>.toml)."""
    return ZOO_DIR / f"{name}.toml"


def load_config(name: str, path: str | Path | None = None) -> dict[str, dict[str, Any]]:
    """The config of model `name`: sections [model] (hyper-parameters), [train] (TrainConfig) and [quick] (bench
    --quick overrides of [train]), read from `path` or zoo/<name>.toml; empty sections when there is no file."""
    get(name)
    p = Path(path) if path is not None else config_path(name)
    if path is None and not p.is_file():
        return {s: {} for s in CONFIG_SECTIONS}
    raw = read_toml(p, "config file")
    unknown = sorted(set(raw) - set(CONFIG_SECTIONS))
    if unknown:
        raise TrajkitError(f"{p}: unknown section(s) {unknown}; known: {', '.join(CONFIG_SECTIONS)}")
    return {s: dict(raw.get(s, {})) for s in CONFIG_SECTIONS}


def load(directory: str | Path, expect_name: str | None = None) -> TrajectoryModel:
    """Load the trained model in `directory`, whichever registered model wrote it (or refuse one not `expect_name`)."""
    from trajkit.models.base import read_model_meta

    meta = read_model_meta(directory, expect_name=expect_name)
    return get(meta["name"]).load(directory)
