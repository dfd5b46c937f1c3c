"""trajkit: data pipelines and a model zoo for heterogeneous trajectory datasets.

Data flows one way: readers -> stages -> table -> windows -> models -> metrics.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from trajkit.core.errors import TrajkitError
from trajkit.table.schema import TrackTable, read_table, write_table

if TYPE_CHECKING:
    from pathlib import Path

    from trajkit.models.base import TrajectoryModel

__all__ = ["TrajkitError", "TrackTable", "load", "read_table", "write_table"]
__version__ = "0.1.0"


def load(model: str | Path, horizon: tuple[int, int] | None = None) -> TrajectoryModel:
    """A model by name or folder: `trajkit.load("rrnn_vel@citr_h12")` (shipped pretrained weights), a `trajkit
    train` folder, or `"ctrv"` (no weights; `horizon` (observed, predicted steps) default 20+12). Imports torch on
    first call only (trajkit.models.pretrained)."""
    from trajkit.models.pretrained import load as load_model

    return load_model(model, horizon)
