"""Settings read from the environment, in one place."""

from __future__ import annotations

import os
from pathlib import Path

from trajkit.core.errors import TrajkitError

CHECKOUT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
"""`../shared/data` beside a source checkout of trajkit (this file is trajkit/core/settings.py in it)."""


def data_root() -> Path | None:
    """Folder of real datasets (SDD, DUT, CITR, ETH/UCY): $TRAJKIT_DATA when set (an error when it is not a folder,
    so real-data tests cannot skip silently), else ../shared/data beside the checkout or the working folder, if
    present; None when there is none."""
    env = os.environ.get("TRAJKIT_DATA")
    if env:
        p = Path(env)
        if not p.is_dir():
            raise TrajkitError(f"TRAJKIT_DATA={env} is not a folder (unset it to run without the real data)")
        return p
    for cand in (CHECKOUT_DATA, Path.cwd().parent / "shared" / "data"):
        if cand.is_dir():
            return cand
    return None
