"""The configs shipped inside the package: `zoo/` (model configs and cards) and `pipelines/` (dataset specs), kept
at the top of the repository for people to read and installed as the packages `trajkit.zoo` and `trajkit.pipelines`
(pyproject's package-dir mapping), so an installed trajkit reads the same files as a checkout. Found through
importlib.resources; a checkout run without installing (PYTHONPATH=repo, as on a GPU machine's own python) reads
the folders at the top of the repository. A missing one is an error, never a silent default."""

from __future__ import annotations

import importlib.resources
from pathlib import Path

from trajkit.core.errors import TrajkitError

KINDS = {"zoo": "trajkit.zoo", "pipelines": "trajkit.pipelines"}
"""Folder name -> the package it is installed as."""


def folder(kind: str) -> Path:
    """The installed folder of `kind` ("zoo" or "pipelines"), else the checkout's own (a trajkit imported from a
    repository that was not installed); an error when neither is there."""
    try:
        return Path(str(importlib.resources.files(KINDS[kind])))
    except ModuleNotFoundError:
        checkout = Path(__file__).resolve().parents[2] / kind  # trajkit/core/resources.py -> the repository root
        if (checkout / "__init__.py").is_file():
            return checkout
        raise TrajkitError(f"the packaged {kind}/ folder ({KINDS[kind]}) is not installed; "
                           "reinstall trajkit (pip install .)") from None


def available(kind: str, suffix: str = ".toml") -> list[str]:
    """Names (file stems) of the packaged files of `kind` with `suffix`, sorted."""
    return sorted(p.stem for p in folder(kind).glob(f"*{suffix}"))


def packaged(kind: str, name: str, suffix: str = ".toml") -> Path:
    """The packaged file `<kind>/<name><suffix>`; an error naming it and the available ones when it is missing."""
    path = folder(kind) / f"{name}{suffix}"
    if not path.is_file():
        have = ", ".join(available(kind, suffix)) or "-"
        raise TrajkitError(f"no packaged {kind}/{name}{suffix} (installed: {have})")
    return path
