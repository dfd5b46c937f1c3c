"""Where a result came from: the commit of the checkout that produced it, written into results and model cards so
a figure can be traced to its code."""

from __future__ import annotations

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
