"""The code part of the bench cache key (trajkit.core.provenance.code_hash, issue 25 item 4): it follows a model's
imports, so a code edit the model can reach retrains it, and a docstring, a comment or an unrelated module does
not."""

from __future__ import annotations

import shutil

from trajkit.core import provenance
from trajkit.core.provenance import code_hash
from trajkit.eval import benchmark


def _pkg(root):
    pkg = root / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text('"""The package."""\n')
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "model.py").write_text('"""A model."""\nfrom pkg.sub import cells\n\n\ndef f(x):\n    """Doc."""\n'
                                  "    return cells.g(x)  # a comment\n")
    (pkg / "sub" / "cells.py").write_text("def g(x):\n    return 2 * x\n")
    (pkg / "sub" / "kernel.cpp").write_text("int g(int x) { return 2 * x; }\n")
    (pkg / "other.py").write_text("def h():\n    return 1\n")
    return pkg


def test_code_hash_follows_imports_and_ignores_docs(tmp_path):
    pkg = _pkg(tmp_path)

    def key():
        return code_hash(("pkg.model",), root=pkg, package="pkg")

    base = key()
    edits = {  # file: (edit, changes the key?)
        "model.py": [("Doc.", "Another doc."), ("# a comment", "# another"), ("A model.", "Models.")],
        "other.py": [("return 1", "return 2")],
        "__init__.py": [("The package.", "The pkg.")],
    }
    for rel, changes in edits.items():
        f = pkg / rel
        for old, new in changes:
            text = f.read_text()
            f.write_text(text.replace(old, new))
            assert key() == base, (rel, old)
            f.write_text(text)
    for rel, old, new in (("sub/cells.py", "2 * x", "3 * x"), ("model.py", "cells.g(x)", "cells.g(x) + 1"),
                          ("sub/kernel.cpp", "2 * x", "3 * x")):
        f = pkg / rel
        text = f.read_text()
        f.write_text(text.replace(old, new))
        assert key() != base, rel
        f.write_text(text)
    assert key() == base


def test_the_bench_key_covers_the_models_training_code_and_not_the_rest(tmp_path):
    """On a copy of trajkit: RRNN-Vel's key moves with its cells, kernels, loss, windows and training loop, not with
    a docstring or with the LiDAR pipeline."""
    copy = tmp_path / "trajkit"
    shutil.copytree(provenance.PACKAGE_ROOT, copy, ignore=shutil.ignore_patterns("__pycache__"))

    def key():
        return code_hash(("trajkit.models.response_rnn.model", *benchmark.TRAINING_MODULES), root=copy)

    base = key()
    for rel in ("models/kernels/grouped.py", "models/kernels/fused_rollout.cpp", "models/kernels/fused_math.h",
                "models/gaussian.py", "table/windows.py", "table/batch.py", "models/training.py",
                "models/response_rnn/net.py"):
        f = copy / rel
        old = f.read_bytes()
        f.write_bytes(old + (b"\nX_ = 1\n" if rel.endswith(".py") else b"\n// x\n"))
        assert key() != base, rel
        f.write_bytes(old)
    for rel, extra in (("models/training.py", b"\n# a comment\n"), ("robot/fusion.py", b"\nX_ = 1\n")):
        f = copy / rel
        old = f.read_bytes()
        f.write_bytes(old + extra)
        assert key() == base, rel
        f.write_bytes(old)
    f = copy / "models" / "training.py"
    old = f.read_text()
    f.write_text(old.replace('"""The generic training loop', '"""The training loop', 1))
    assert key() == base  # a docstring edit
