"""The shared pipeline stages after a reader: world-frame tracks -> 15 Hz grid -> type filter -> folds ->
standardisation -> a canonical TrackTable. Every dataset pipeline (SDD, ARATH, DUT, CITR) ends here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from trajkit.errors import TrajkitError
from trajkit.resampling import resample_tracks
from trajkit.schema import AGENT_TYPES, GRID_HZ, N_FOLDS, TrackTable, sort_frame

TRACK_COLUMNS = ("dataset", "scene", "agent_id", "agent_type", "controlled", "t", "x", "y")
"""Columns of world-frame tracks handed to the shared stages (t in seconds, x/y in metres, any rate)."""


@dataclass
class StageSettings:
    """Settings of the shared stages, as read from a pipeline spec."""

    hz: float = GRID_HZ
    max_gap_s: float = 0.5
    exclude_types: tuple[str, ...] = ()
    n_folds: int = N_FOLDS
    test_fold: int = N_FOLDS - 1

    def check(self) -> None:
        """Refuse settings that cannot give a valid table."""
        if self.hz != GRID_HZ:
            raise TrajkitError(f"the canonical table is on a {GRID_HZ:g} Hz grid; got hz = {self.hz}")
        if self.n_folds != N_FOLDS:
            raise TrajkitError(f"the canonical table has {N_FOLDS} folds; got n_folds = {self.n_folds}")
        if not 0 <= self.test_fold < self.n_folds:
            raise TrajkitError(f"test_fold must be in 0..{self.n_folds - 1}, got {self.test_fold}")
        bad = [t for t in self.exclude_types if t not in AGENT_TYPES]
        if bad:
            raise TrajkitError(f"exclude_types names unknown type(s) {bad}; known: {', '.join(AGENT_TYPES)}")


def exclude_frames_with_types(grid: pd.DataFrame, types: tuple[str, ...]) -> tuple[pd.DataFrame, dict[str, int]]:
    """Drop every (scene, frame) in which an agent of one of `types` is present, so no window can contain one."""
    if not types or grid.empty:
        return grid, {"frames": 0, "rows": 0}
    is_excluded = grid["agent_type"].astype(str).isin(types).to_numpy()
    bad = grid.loc[is_excluded, ["scene", "frame"]].drop_duplicates()
    if bad.empty:
        return grid, {"frames": 0, "rows": 0}
    key = pd.MultiIndex.from_frame(grid[["scene", "frame"]])
    drop = key.isin(pd.MultiIndex.from_frame(bad))
    return grid[~drop].reset_index(drop=True), {"frames": int(len(bad)), "rows": int(drop.sum())}


def assign_folds(grid: pd.DataFrame, n_folds: int = N_FOLDS) -> np.ndarray:
    """Fold per row: contiguous time blocks per scene, fold k covering the k-th 1/n of the scene's frame span."""
    frame = grid["frame"].to_numpy()
    scene_codes, _ = pd.factorize(grid["scene"])
    fmin = pd.Series(frame).groupby(scene_codes).transform("min").to_numpy()
    fmax = pd.Series(frame).groupby(scene_codes).transform("max").to_numpy()
    span = fmax - fmin + 1
    fold = ((frame - fmin) * n_folds) // span
    return np.clip(fold, 0, n_folds - 1).astype(np.int8)


def fit_standardisation(grid: pd.DataFrame, test_fold: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of x and y over the rows of every fold but `test_fold` (never fitted on test data)."""
    train = grid["fold"].to_numpy() != test_fold
    if not train.any():
        raise TrajkitError("no rows outside the test fold: cannot fit the standardisation")
    xy = grid.loc[train, ["x", "y"]].to_numpy(np.float64)
    mean = xy.mean(axis=0)
    std = xy.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)
    return mean, std


def build_table(
    tracks: pd.DataFrame, settings: StageSettings, meta: dict[str, Any] | None = None
) -> TrackTable:
    """Run the shared stages on world-frame `tracks` (TRACK_COLUMNS) and return the canonical TrackTable.

    `meta` (provenance, transforms, drop counts from the reader) is extended with the stages' own records.
    """
    settings.check()
    missing = [c for c in TRACK_COLUMNS if c not in tracks.columns]
    if missing:
        raise TrajkitError(f"tracks handed to the shared stages lack column(s) {missing}")
    meta = dict(meta or {})
    agents = tracks.drop_duplicates(["dataset", "scene", "agent_id"])[
        ["dataset", "scene", "agent_id", "agent_type", "controlled"]
    ]
    grid, rstats = resample_tracks(
        tracks[["dataset", "scene", "agent_id", "t", "x", "y"]],
        hz=settings.hz,
        max_gap_s=settings.max_gap_s,
        keys=("dataset", "scene", "agent_id"),
    )
    grid = grid.merge(agents, on=["dataset", "scene", "agent_id"], how="left", validate="many_to_one")
    grid, excl = exclude_frames_with_types(grid, settings.exclude_types)
    if grid.empty:
        raise TrajkitError("no rows left after resampling and type exclusion: nothing to write")
    grid["fold"] = assign_folds(grid, settings.n_folds)
    mean, std = fit_standardisation(grid, settings.test_fold)
    grid["x_std"] = (grid["x"].to_numpy() - mean[0]) / std[0]
    grid["y_std"] = (grid["y"].to_numpy() - mean[1]) / std[1]
    grid["agent_type"] = grid["agent_type"].astype(str)
    grid["controlled"] = grid["controlled"].astype(bool)

    folds = sorted(set(range(settings.n_folds)) - {settings.test_fold})
    meta["standardisation"] = {
        "mean": [float(mean[0]), float(mean[1])],
        "std": [float(std[0]), float(std[1])],
        "dims": ["x", "y"],
        "fitted_on_folds": folds,
        "test_fold": settings.test_fold,
    }
    meta["grid_hz"] = settings.hz
    meta["n_folds"] = settings.n_folds
    dropped = dict(meta.get("dropped", {}))
    dropped["rows_in_frames_with_excluded_types"] = excl["rows"]
    dropped["frames_with_excluded_types"] = excl["frames"]
    meta["dropped"] = dropped
    meta["resampling"] = {**asdict(rstats), "max_gap_s": settings.max_gap_s}
    counts = grid.groupby("agent_type", observed=True)["agent_id"].count()
    meta["rows_by_type"] = {str(k): int(v) for k, v in counts.items()}
    meta["rows"] = int(len(grid))
    return TrackTable(df=sort_frame(grid), meta=meta)
