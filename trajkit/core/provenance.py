"""Where a result came from: the commit of the checkout that produced it (written into results and model cards, so
a figure can be traced to its code), and a hash of the code a model's training runs (the bench cache's key)."""

from __future__ import annotations

import ast
import hashlib
import subprocess
from pathlib import Path


def source_commit() -> str:
    """The short commit of trajkit's checkout, with "+dirty" when tracked files differ from it; "unknown" outside a
    git checkout (an installed wheel)."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")


PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The installed trajkit package folder."""

KERNEL_SOURCES = ("*.cpp", "*.h")
"""Non-Python sources a module's folder may compile at run time (the fused C++ kernels): hashed by bytes with it."""


def _module_file(root: Path, package: str, name: str) -> Path | None:
    """The source file of module `name` (dotted, under `package`) in `root`, or None when it is not one."""
    parts = name.split(".")
    if parts[0] != package:
        return None
    base = root.joinpath(*parts[1:])
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _imports(tree: ast.AST, package: str) -> set[str]:
    """The `package` modules an AST imports (`from a.b import c` names a.b and, if it is a module, a.b.c)."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == package}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == package:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def _fingerprint(tree: ast.Module) -> str:
    """The code of a module without its comments and docstrings (ast.dump after dropping every docstring)."""
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and body \
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, include_attributes=False)


def code_hash(modules: tuple[str, ...], root: Path = PACKAGE_ROOT, package: str = "trajkit") -> str:
    """SHA-256 of the code that `modules` can run: every `package` module they import, transitively (and the
    packages' __init__ modules an import runs), each as its code without comments and docstrings, plus the C++
    sources beside any of them. What a trained model's cache key needs: an edit that can change training changes
    it, a docstring, a comment or an unrelated module does not."""
    seen: dict[str, tuple[Path, str]] = {}  # module -> (its file, its fingerprint): each file read and parsed once
    todo = list(modules)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        f = _module_file(root, package, name)
        if f is None:
            continue
        tree = ast.parse(f.read_bytes())
        parents = [".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)]
        todo += parents + sorted(_imports(tree, package))  # (before _fingerprint, which drops the docstrings)
        seen[name] = (f, _fingerprint(tree))
    h = hashlib.sha256()
    folders = set()
    for name in sorted(seen):
        f, code = seen[name]
        h.update(name.encode() + b"\0" + code.encode() + b"\0")
        folders.add(f.parent)
    for folder in sorted(folders):
        for f in sorted(p for pat in KERNEL_SOURCES for p in folder.glob(pat)):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()
