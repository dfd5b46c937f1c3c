"""Atomic file output: write to a temporary file beside the target, then rename, so no partial output is left."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from trajkit.core.errors import TrajkitError


def ensure_writable_dir(path: str | os.PathLike) -> Path:
    """Create `path` (and parents) if needed and check that files can be written there."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise TrajkitError(f"cannot create output folder {p}: {e.strerror or e}") from None
    if not p.is_dir():
        raise TrajkitError(f"output path {p} exists and is not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise TrajkitError(f"output folder {p} is not writable")
    return p


def check_writable(path: str | os.PathLike) -> Path:
    """Check, without creating anything, that a folder could be written at `path`: it is a writable folder, or
    its nearest existing ancestor is (so a failed run leaves no empty output folder behind)."""
    p = Path(path)
    probe = p
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe == p and not p.is_dir():
        raise TrajkitError(f"output path {p} exists and is not a folder")
    if not probe.is_dir():
        raise TrajkitError(f"cannot create output folder {p}: {probe} is not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise TrajkitError(f"output folder {p} is not writable" if probe == p else
                           f"cannot create output folder {p}: {probe} is not writable")
    return p


def _missing_parents(p: Path) -> list[Path]:
    """The folders from `p` upwards that do not exist yet (deepest first)."""
    out = []
    while not p.exists() and p.parent != p:
        out.append(p)
        p = p.parent
    return out


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success rename it onto `target`, else delete it (and the
    folders made for it)."""
    target = Path(target)
    made = _missing_parents(target.parent)
    ensure_writable_dir(target.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o644)
        os.replace(tmp_path, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        for d in made:
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a not-yet-existing path beside `target` to build a folder (or file) at; on success it replaces
    `target` (whatever was there), on failure it is removed. Nothing partial is ever left at `target`."""
    target = Path(target)
    ensure_writable_dir(target.parent)
    holder = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    tmp = holder / target.name
    try:
        yield tmp
        if target.is_dir() and not target.is_symlink():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
        os.replace(tmp, target)
    finally:
        shutil.rmtree(holder, ignore_errors=True)


def read_toml(path: str | os.PathLike, what: str = "TOML file") -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed one is a TrajkitError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise TrajkitError(f"{path}: no such {what}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise TrajkitError(f"{path}: not valid TOML ({e})") from None


def write_text_atomic(target: str | os.PathLike, text: str) -> Path:
    """Write a text file atomically and return its path."""
    with atomic_path(target) as tmp:
        tmp.write_text(text)
    return Path(target)
