"""The house: data flows one way through the layers (no module imports a layer above its own, no import cycle),
no module is over 500 lines, every subpackage is in the wheel, and a non-editable install of the wheel works from
outside the repository and writes the same table bytes as the editable install."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "trajkit"

ALLOWED = {
    "core": {"core"},
    "table": {"core", "table"},
    "datasets": {"core", "table", "datasets"},
    "robot": {"core", "table", "robot"},
    "sim": {"core", "table", "robot", "sim"},
    "models": {"core", "table", "models"},
    "planning": {"core", "table", "models", "planning"},
    "eval": {"core", "table", "models", "planning", "eval"},
    "app": {"core", "table", "datasets", "robot", "sim", "models", "planning", "eval", "app"},
    "cli": {"core", "table", "datasets", "robot", "sim", "models", "planning", "eval", "app", "cli"},
}
"""Which layers each layer may import (datasets/robot -> table -> models -> planning -> eval -> app -> cli; core below
all)."""


def _modules() -> dict[str, Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        rel = f.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out[".".join(parts)] = f
    return out


def _imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """Every trajkit module each module imports, at any depth of its code (inside functions too)."""
    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = {m: set() for m in mods}
    for m, f in mods.items():
        pkg = m if f.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(f.read_text())):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            for n in names:
                r = resolve(n) if n.split(".")[0] == "trajkit" else None
                if r and r != m and not (mods[r].name == "__init__.py" and m.startswith(r + ".")):
                    edges[m].add(r)
    return edges


def _layer(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else None  # trajkit/__init__ itself: no layer


def test_layers_import_downwards_only():
    edges = _imports(_modules())
    wrong = []
    for m, targets in edges.items():
        lm = _layer(m)
        if lm is None or lm == "__main__":
            continue
        assert lm in ALLOWED, f"{m}: layer {lm!r} is not in the architecture (tests/test_architecture.py ALLOWED)"
        wrong += [f"{m} -> {t}" for t in targets if _layer(t) is not None and _layer(t) not in ALLOWED[lm]]
    assert not wrong, "imports against the data flow:\n" + "\n".join(sorted(wrong))


def test_no_import_cycle():
    edges = _imports(_modules())
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(v: str) -> None:
        state[v] = 1
        stack.append(v)
        for w in sorted(edges[v]):
            if state.get(w) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(w):] + [w]))
            if w not in state:
                visit(w)
        stack.pop()
        state[v] = 2

    for v in sorted(edges):
        if v not in state:
            visit(v)


def test_no_private_name_is_imported_across_modules():
    """A module's _names are its own: what another module needs is public (issue 25 item 2)."""
    found = []
    for f in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("trajkit"):
                found += [f"{f.relative_to(ROOT)}: {node.module}.{a.name}" for a in node.names
                          if a.name.startswith("_") and not a.name.startswith("__")]
    assert not found, found


def test_no_module_over_500_lines():
    sources = [f for f in PKG.rglob("*") if f.suffix in (".py", ".cpp", ".h")]
    long = {str(f.relative_to(ROOT)): n for f in sources if (n := len(f.read_text().splitlines())) > 500}
    assert not long, long


def test_every_subpackage_is_in_the_wheel():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {".".join(p.relative_to(ROOT).parts) for p in PKG.rglob("*") if (p / "__init__.py").is_file()} | {"trajkit"}
    assert found | {"trajkit.zoo", "trajkit.pipelines"} == listed
    assert cfg["package-dir"] == {"trajkit.zoo": "zoo", "trajkit.pipelines": "pipelines"}


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory) -> Path:
    """A fresh venv with trajkit installed from its wheel (not editable); its dependencies come from this
    environment's site-packages through a path entry (so nothing downloads, and the editable finder stays out)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # build from a copy: setuptools leaves build/ and *.egg-info in the tree it builds
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "out", "runs", "build", "*.egg-info",
                                                             "__pycache__", ".*_cache"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp),
                    str(src)], check=True, capture_output=True)
    wheel = next(tmp.glob("trajkit-*.whl"))
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    site = next(venv.glob("lib/python*/site-packages"))
    deps = next(p for p in map(Path, sys.path) if p.name == "site-packages" and (p / "torch").is_dir())
    (site / "trajkit_deps.pth").write_text(str(deps) + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "-q",
                    "--no-deps", "--no-index", str(wheel)], check=True, capture_output=True)
    return venv


def test_wheel_install_works_outside_the_repo(wheel_venv, tmp_path, sdd_root):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    cli = str(wheel_venv / "bin" / "trajkit")
    where = subprocess.run([str(wheel_venv / "bin" / "python"), "-c",
                            "import trajkit, trajkit.zoo as z; print(trajkit.__file__); print(z.__file__)"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout
    assert str(ROOT) not in where and str(wheel_venv) in where  # the installed copy, configs included
    models = subprocess.run([cli, "models"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert models.returncode == 0, models.stderr
    assert "rrnn_vel\tRRNN-Vel" in models.stdout
    out = subprocess.run([cli, "run", "sdd", "--root", str(sdd_root), "--scenes", "quad_0", "--out", "OUT"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    editable = shutil.which("trajkit", path=str(Path(sys.executable).parent))
    ref = subprocess.run([editable, "run", "sdd", "--root", str(sdd_root), "--scenes", "quad_0", "--out", "REF"],
                         cwd=tmp_path, env=env, capture_output=True, text=True)
    assert ref.returncode == 0, ref.stderr
    assert (tmp_path / "OUT" / "sdd.parquet").read_bytes() == (tmp_path / "REF" / "sdd.parquet").read_bytes()


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "bench").glob("*.py")))
def test_bench_scripts_import(script):
    """The benchmarks are not timed tests, but they must still run against the current layout."""
    r = subprocess.run([sys.executable, str(ROOT / "bench" / script), "--help"], cwd=ROOT, capture_output=True,
                       text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
