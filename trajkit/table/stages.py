"""The shared pipeline stages after a reader: world-frame tracks -> the grid (15 Hz unless `[stages] hz` says
otherwise) -> type filter -> folds -> standardisation -> a canonical TrackTable. Every dataset pipeline (SDD, ARATH,
DUT, CITR, ETH/UCY) ends here. The standardisation is reduced from per-scene partial sums in the scenes' input order
(trajkit.core.moments), not computed over all rows at once.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from pandas.api.types import union_categoricals

from trajkit.core.config import STRICT
from trajkit.core.errors import TrajkitError
from trajkit.core.moments import Moments, reduce_moments
from trajkit.table.resampling import ResampleStats, resample_arrays
from trajkit.table.schema import AGENT_TYPES, GRID_HZ, N_FOLDS, TrackTable

TRACK_COLUMNS = ("dataset", "scene", "agent_id", "agent_type", "controlled", "t", "x", "y")
"""Columns of world-frame tracks handed to the shared stages (t in seconds, x/y in metres, any rate)."""


FOLD_MODES = ("time", "scenes")
"""How rows are cut into folds: by time within each scene (long recordings: SDD, the herd), or whole scenes (many
short clips: DUT, CITR; a clip of ten seconds cut in fifths holds no window of the longer horizons)."""


@dataclass
class StageSettings:
    """Settings of the shared stages, as read from a pipeline spec."""

    __pydantic_config__ = STRICT

    hz: float = GRID_HZ
    max_gap_s: float = 0.5
    exclude_types: tuple[str, ...] = ()
    n_folds: int = N_FOLDS
    test_fold: int = N_FOLDS - 1
    folds: str = "time"  # "time": contiguous fifths of each scene; "scenes": whole scenes, round robin by name

    def check(self) -> None:
        """Refuse settings that cannot give a valid table."""
        if not (np.isfinite(self.hz) and 0 < self.hz <= 1000):
            raise TrajkitError(f"hz must be a grid rate in (0, 1000] Hz, got {self.hz}")
        if not (np.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise TrajkitError(f"max_gap_s must be positive, got {self.max_gap_s}")
        if self.n_folds != N_FOLDS:
            raise TrajkitError(f"the canonical table has {N_FOLDS} folds; got n_folds = {self.n_folds}")
        if not 0 <= self.test_fold < self.n_folds:
            raise TrajkitError(f"test_fold must be in 0..{self.n_folds - 1}, got {self.test_fold}")
        if self.folds not in FOLD_MODES:
            raise TrajkitError(f"folds must be one of {', '.join(FOLD_MODES)}, got {self.folds!r}")
        bad = [t for t in self.exclude_types if t not in AGENT_TYPES]
        if bad:
            raise TrajkitError(f"exclude_types names unknown type(s) {bad}; known: {', '.join(AGENT_TYPES)}")


Tracks = pd.DataFrame | Mapping[str, Any]
"""World-frame tracks: a DataFrame, or a mapping of column name -> array (cheaper for large inputs)."""


def concat_tracks(frames: list[Tracks]) -> dict[str, Any]:
    """Concatenate per-scene tracks column by column; string columns become categoricals (no DataFrame copies)."""
    if not frames:
        raise TrajkitError("no tracks to concatenate")
    out: dict[str, Any] = {}
    for c in TRACK_COLUMNS:
        cols = [f[c] for f in frames]
        if c in ("dataset", "scene", "agent_type"):
            cats = [col if isinstance(col, pd.Categorical) else pd.Categorical(col) for col in cols]
            out[c] = union_categoricals(cats, sort_categories=True)
        else:
            out[c] = np.concatenate([np.asarray(col) for col in cols])
    return out


def _codes(col: pd.Series, sort: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Integer codes and unique values of a column (fast for categoricals)."""
    codes, uniques = pd.factorize(col, sort=sort)
    return codes.astype(np.int64), np.asarray(uniques, dtype=object)


def scene_moments(vals: np.ndarray, train: np.ndarray, scene: np.ndarray, order: np.ndarray) -> list[Moments]:
    """Partial sums of the training rows of each scene, for scene codes `order` (the sources' local order): the
    standardisation is reduced from these, so it is the same whether the sources were read together or apart.
    Rows must be sorted by `scene`."""
    lo = np.searchsorted(scene, order, side="left")
    hi = np.searchsorted(scene, order, side="right")
    return [Moments.of(vals[a:b][train[a:b]]) for a, b in zip(lo, hi, strict=True)]


class _Codes(NamedTuple):
    """Integer codes of the input tracks (one entry per input row unless said otherwise)."""

    scene: np.ndarray  # scene code in appearance order
    scene_names_in: np.ndarray  # the names by appearance code
    by_name: np.ndarray  # name order -> appearance code
    name_rank: np.ndarray  # appearance code -> name order
    ds_of_scene: np.ndarray  # dataset code of each scene (appearance code)
    dataset_names: np.ndarray
    agent: np.ndarray
    type_code: np.ndarray  # index into AGENT_TYPES
    controlled: np.ndarray


class _GridRows(NamedTuple):
    """The rows on the grid: scene code (name order), agent id, type code, controlled flag, frame, values [M, 2]."""

    scene: np.ndarray
    agent: np.ndarray
    type: np.ndarray
    ctrl: np.ndarray
    frame: np.ndarray
    vals: np.ndarray

    def take(self, index: np.ndarray) -> _GridRows:
        """The rows at `index` (a boolean mask or positions), every column alike."""
        return _GridRows(*(col[index] for col in self))


def build_table(
    tracks: Tracks, settings: StageSettings, meta: dict[str, Any] | None = None
) -> TrackTable:
    """Run the shared stages on world-frame `tracks` (TRACK_COLUMNS) and return the canonical TrackTable.

    Vectorised over all agents and scenes (integer keys, no per-row Python). `meta` (provenance, transforms,
    drop counts from the reader) is extended with the stages' own records. Steps: check the input, encode it as
    integer codes, resample onto the grid, drop the frames of excluded types, sort canonically, cut the folds,
    standardise, and record what each stage did.
    """
    _check_input(tracks, settings)
    meta = dict(meta or {})
    codes = _encode(tracks)
    rows, rstats = _resample(tracks, codes, settings)
    rows, dropped_frames, dropped_rows = _exclude_types(rows, settings)
    if len(rows.frame) == 0:
        raise TrajkitError("no rows left after resampling and type exclusion: nothing to write")
    # Canonical order: scene (by name), frame, agent_id.
    rows = rows.take(np.lexsort((rows.agent, rows.frame, rows.scene)))
    fold, fold_by, n_present = _folds(rows, settings)
    mean, std, std_vals = _standardise(rows, fold, codes.name_rank, settings)
    df = _frame(rows, codes, fold, std_vals, settings)
    meta["standardisation"] = {
        "mean": [float(mean[0]), float(mean[1])],
        "std": [float(std[0]), float(std[1])],
        "dims": ["x", "y"],
        "fitted_on_folds": sorted(set(range(settings.n_folds)) - {settings.test_fold}),
        "test_fold": settings.test_fold,
    }
    meta["grid_hz"] = settings.hz
    meta["n_folds"] = settings.n_folds
    if fold_by != "time":  # tables cut by time (all before this setting) do not record it: same bytes
        meta["folds"] = fold_by
    elif settings.folds != "time":
        meta["folds_note"] = (f"folds = \"{settings.folds}\" asked for, but {n_present} scene(s) cannot fill "
                              f"{settings.n_folds} folds: cut by time instead")
    dropped = dict(meta.get("dropped", {}))
    dropped["rows_in_frames_with_excluded_types"] = dropped_rows
    dropped["frames_with_excluded_types"] = dropped_frames
    meta["dropped"] = dropped
    meta["resampling"] = {**asdict(rstats), "max_gap_s": settings.max_gap_s}
    n_by_type = np.bincount(rows.type, minlength=len(AGENT_TYPES))
    meta["rows_by_type"] = {AGENT_TYPES[i]: int(c) for i, c in enumerate(n_by_type) if c}
    scene_names = codes.scene_names_in[codes.by_name]
    n_by_scene = np.bincount(rows.scene, minlength=len(scene_names))
    meta["rows_by_scene"] = {str(scene_names[i]): int(c) for i, c in enumerate(n_by_scene)}
    meta["rows"] = int(len(df))
    return TrackTable(df=df, meta=meta)


def _check_input(tracks: Tracks, settings: StageSettings) -> None:
    """Refuse bad settings, missing columns and empty tracks."""
    settings.check()
    missing = [c for c in TRACK_COLUMNS if c not in tracks]
    if missing:
        raise TrajkitError(f"tracks handed to the shared stages lack column(s) {missing}")
    if len(tracks["t"]) == 0:
        raise TrajkitError("no tracks to build a table from")


def _encode(tracks: Tracks) -> _Codes:
    """The input's scenes, datasets, agents and types as integer codes; refuses a scene in two datasets, an agent
    id outside 0 .. 2^31-1 and an unknown type."""
    scene, scene_names_in = _codes(tracks["scene"], sort=False)  # appearance order: input stays sorted
    dataset, dataset_names = _codes(tracks["dataset"])
    by_name = np.argsort(scene_names_in.astype(str), kind="stable")  # name order -> appearance code
    ds_of_scene = np.full(len(scene_names_in), -1)
    ds_of_scene[scene] = dataset
    if (ds_of_scene[scene] != dataset).any():
        raise TrajkitError("a scene name appears in two datasets: scene names must be unique within a table")
    agent = np.asarray(tracks["agent_id"], dtype=np.int64)
    if agent.min() < 0 or agent.max() >= 2**31:
        raise TrajkitError("agent_id must be in 0 .. 2^31-1")
    raw_types = tracks["agent_type"]
    if isinstance(getattr(raw_types, "dtype", None), pd.CategoricalDtype):
        raw_types = pd.Categorical(raw_types)
        lut = np.array([AGENT_TYPES.index(c) if c in AGENT_TYPES else -1 for c in raw_types.categories], np.int64)
        type_code = lut[np.asarray(raw_types.codes)]
    else:
        type_code = np.asarray(pd.Categorical(np.asarray(raw_types, dtype=object), categories=AGENT_TYPES).codes,
                               dtype=np.int64)
    if (type_code < 0).any():
        bad = sorted({str(x) for x in np.asarray(tracks["agent_type"], dtype=object)[type_code < 0]})
        raise TrajkitError(f"unknown agent type(s) {bad}; known: {', '.join(AGENT_TYPES)}")
    return _Codes(scene=scene, scene_names_in=scene_names_in, by_name=by_name, name_rank=np.argsort(by_name),
                  ds_of_scene=ds_of_scene, dataset_names=dataset_names, agent=agent, type_code=type_code,
                  controlled=np.asarray(tracks["controlled"], dtype=bool))


def _resample(tracks: Tracks, codes: _Codes, settings: StageSettings) -> tuple[_GridRows, ResampleStats]:
    """Every agent's track on the grid (resampling.resample_arrays), with its attributes; scene codes in name
    order from here on."""
    key = (codes.scene << 32) | codes.agent
    xy = np.column_stack([np.asarray(tracks["x"], np.float64), np.asarray(tracks["y"], np.float64)])
    out_key, frame, vals, first, rstats = resample_arrays(
        key, np.asarray(tracks["t"], np.float64), xy, hz=settings.hz, max_gap_s=settings.max_gap_s
    )
    rows = _GridRows(scene=codes.name_rank[out_key >> 32], agent=out_key & 0xFFFFFFFF, type=codes.type_code[first],
                 ctrl=codes.controlled[first], frame=frame, vals=vals)
    return rows, rstats


def _exclude_types(rows: _GridRows, settings: StageSettings) -> tuple[_GridRows, int, int]:
    """Type exclusion: drop every (scene, frame) holding an agent of an excluded type; (rows, frames dropped, rows
    dropped)."""
    excl_codes = [AGENT_TYPES.index(t) for t in settings.exclude_types]
    if not excl_codes or not len(rows.frame):
        return rows, 0, 0
    frame = rows.frame
    f0 = frame.min()
    fkey = rows.scene * (frame.max() - f0 + 1) + (frame - f0)
    bad = np.unique(fkey[np.isin(rows.type, excl_codes)])
    if not len(bad):
        return rows, 0, 0
    drop = np.isin(fkey, bad)
    return rows.take(~drop), int(len(bad)), int(drop.sum())


def _folds(rows: _GridRows, settings: StageSettings) -> tuple[np.ndarray, str, int]:
    """The fold of each row (canonical order), how they were cut and the number of scenes: contiguous fifths of
    each scene's frame span (rows of a scene are contiguous), or whole scenes dealt round robin in name order (by
    time where too few scenes to deal)."""
    scene, frame = rows.scene, rows.frame
    present = np.unique(scene)
    fold_by = settings.folds if len(present) >= settings.n_folds else "time"
    if fold_by == "scenes":
        rank = np.searchsorted(present, scene)
        fold = (rank % settings.n_folds).astype(np.int8)
    else:
        starts = np.flatnonzero(np.r_[True, scene[1:] != scene[:-1]])
        fmin = np.repeat(frame[starts], np.diff(np.r_[starts, len(frame)]))
        fmax = np.repeat(np.maximum.reduceat(frame, starts), np.diff(np.r_[starts, len(frame)]))
        fold = np.clip(((frame - fmin) * settings.n_folds) // (fmax - fmin + 1), 0,
                       settings.n_folds - 1).astype(np.int8)
    return fold, fold_by, len(present)


def _standardise(rows: _GridRows, fold: np.ndarray, name_rank: np.ndarray, settings: StageSettings
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean, std, standardised values): the statistics of the rows outside the test fold, reduced from per-scene
    partial sums in the scenes' input order (scene_moments); a constant dimension keeps std 1."""
    train = fold != settings.test_fold
    if not train.any():
        raise TrajkitError("no rows outside the test fold: cannot fit the standardisation")
    fitted = reduce_moments(scene_moments(rows.vals, train, rows.scene, name_rank), rows.vals.shape[1])
    mean, std = fitted.mean, fitted.std()
    std = np.where(std > 1e-12, std, 1.0)
    return mean, std, (rows.vals - mean) / std


def _frame(rows: _GridRows, codes: _Codes, fold: np.ndarray, std_vals: np.ndarray, settings: StageSettings
           ) -> pd.DataFrame:
    """The table's rows as the canonical DataFrame (schema.TrackTable's columns)."""
    return pd.DataFrame(
        {
            "dataset": pd.Categorical.from_codes(codes.ds_of_scene[codes.by_name][rows.scene],
                                                 categories=list(codes.dataset_names)),
            "scene": pd.Categorical.from_codes(rows.scene, categories=list(codes.scene_names_in[codes.by_name])),
            "frame": rows.frame,
            "t": rows.frame / settings.hz,
            "agent_id": rows.agent,
            "agent_type": pd.Categorical.from_codes(rows.type, categories=list(AGENT_TYPES)),
            "controlled": rows.ctrl,
            "x": rows.vals[:, 0],
            "y": rows.vals[:, 1],
            "x_std": std_vals[:, 0],
            "y_std": std_vals[:, 1],
            "fold": fold,
        }
    )
