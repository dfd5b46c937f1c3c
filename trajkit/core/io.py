"""Atomic output: a file is written to a temporary beside the target, then renamed; a folder or a set of files in a
folder appears whole or not at all; a failure leaves no partial output and no folder made for it."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import tomllib
from collections.abc import Callable, Iterator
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


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success rename it onto `target`, else delete it (and the
    folders made for it)."""
    target = Path(target)
    made = _missing_dirs(target.parent)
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
        _remove_empty(made)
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


def _missing_dirs(p: Path) -> list[Path]:
    """The folders from `p` upwards that do not exist yet, deepest first (removed again if a write fails)."""
    out = []
    while not p.exists() and p.parent != p:
        out.append(p)
        p = p.parent
    return out


def _remove_empty(dirs: list[Path]) -> None:
    """Remove the folders a failed write made (deepest first), unless something else was put in them meanwhile."""
    for d in dirs:
        with contextlib.suppress(OSError):
            d.rmdir()


def _move_into(stage: Path, out: Path, files: list[Path]) -> None:
    """Move the staged `files` into the existing folder `out` in order, each by one rename onto its old version;
    if a move fails, those already done are undone (old versions put back), so the old set stays whole."""
    done: list[tuple[Path, Path | None]] = []  # (moved-to path, backup of its old version or None)
    made = [d for rel in files for d in _missing_dirs((out / rel).parent)]
    try:
        for rel in files:
            dst, backup = out / rel, None
            dst.parent.mkdir(parents=True, exist_ok=True)
            if dst.exists():  # a hard link keeps the old version in place until the new one replaces it
                backup = stage / ".old" / rel
                backup.parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.link(dst, backup)
                except OSError:  # a file system without hard links
                    shutil.copy2(dst, backup)
            os.replace(stage / rel, dst)
            done.append((dst, backup))
    except BaseException:
        for dst, backup in reversed(done):
            with contextlib.suppress(OSError):
                if backup is None:
                    dst.unlink()
                else:
                    os.replace(backup, dst)
        _remove_empty(made)
        raise


def publish_files(out_dir: str | os.PathLike, files: list[Path], build: Callable[[Path], None]) -> Path:
    """Write `files` (relative paths, main file last) into `out_dir` whole or not at all, keeping its other files:
    `build(stage)` writes them in a hidden folder beside (new `out_dir`: one rename) or inside it (then moved in
    order, so no reader sees a new main file with old companions). A failure changes nothing and leaves no folder."""
    out = Path(out_dir)
    made = _missing_dirs(out)
    try:
        base = ensure_writable_dir(out.parent if made else out)
        holder = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=base))
        try:
            tree = holder / out.name
            tree.mkdir()
            build(tree)
            if made:
                with contextlib.suppress(OSError):
                    os.rename(tree, out)  # refused if `out` appeared meanwhile and holds files: then join it
                    return out
            _move_into(tree, out, files)
        finally:
            shutil.rmtree(holder, ignore_errors=True)
    except BaseException:
        _remove_empty(made)
        raise
    return out


def write_texts(out_dir: str | os.PathLike, texts: dict[str, str]) -> Path:
    """Text files `{name: text}` written into `out_dir` as one unit (`publish_files`, moved in the given order):
    a report's Markdown, CSV and JSON appear together or not at all. Returns `out_dir`."""

    def build(stage: Path) -> None:
        for name, text in texts.items():
            (stage / name).write_text(text)

    return publish_files(out_dir, [Path(n) for n in texts], build)


def json_safe(obj: Any) -> Any:
    """`obj` with NaN floats as None and numpy scalars as Python numbers, so `json.dumps` writes strict JSON
    (`null`, not `NaN`)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and obj != obj:
        return None
    if hasattr(obj, "item"):
        return json_safe(obj.item())
    return obj


def write_report(out_dir: str | os.PathLike, markdown: str, report: dict[str, Any], figures: dict[str, Any],
                 dpi: int = 110) -> Path:
    """A command's report as one unit (`publish_files`): the figures (`{file name: matplotlib figure}`), then
    report.md, then report.json (strict JSON, `json_safe`), the main file, last. Returns `out_dir`."""
    names = [*figures, "report.md", "report.json"]

    def build(stage: Path) -> None:
        for name, fig in figures.items():
            fig.savefig(stage / name, dpi=dpi)
        (stage / "report.md").write_text(markdown)
        (stage / "report.json").write_text(json.dumps(json_safe(report), indent=1))

    return publish_files(out_dir, [Path(n) for n in names], build)


def read_json_object(path: str | os.PathLike, missing: str) -> dict[str, Any]:
    """The JSON object in `path`; one TrajkitError naming the file when it is absent (with `missing`, what that
    means), not valid JSON or not an object."""
    path = Path(path)
    try:
        out = json.loads(path.read_text())
    except FileNotFoundError:
        raise TrajkitError(f"{path}: missing: {missing}") from None
    except json.JSONDecodeError as e:
        raise TrajkitError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(out, dict):
        raise TrajkitError(f"{path}: not a JSON object")
    return out
