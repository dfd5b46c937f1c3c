"""Settings read from the environment, in one place."""

from __future__ import annotations

import os
from pathlib import Path

DEFAULT_DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def data_root() -> Path | None:
    """Folder of real datasets (SDD, DUT, CITR): $TRAJKIT_DATA, else ../shared/data beside the checkout, if present."""
    env = os.environ.get("TRAJKIT_DATA")
    if env:
        p = Path(env)
        return p if p.is_dir() else None
    return DEFAULT_DATA if DEFAULT_DATA.is_dir() else None
