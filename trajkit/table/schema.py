"""The canonical track table: one row per agent per grid step (15 Hz unless a spec says otherwise), its Arrow
schema, metadata, and validated I/O.

This module alone owns the table's layout (documented in docs/format.md). Pipelines write it with
`write_table`; the zoo reads it with `read_table`, which refuses any file that does not match.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute  # noqa: F401  (pa.compute)
import pyarrow.parquet as pq

from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_path

SCHEMA_VERSION = 1
METADATA_KEY = b"trajkit"
GRID_HZ = 15.0
"""The default grid rate; a table's own rate is `TrackTable.grid_hz` (metadata `grid_hz`)."""
N_FOLDS = 5

AGENT_TYPES: tuple[str, ...] = (
    "pedestrian",
    "biker",
    "skater",
    "cart",
    "car",
    "bus",
    "cow",
    "robot",
    "vehicle",
)
"""The closed vocabulary of `agent_type` (lower case). Models index types by their position here."""

ARROW_SCHEMA = pa.schema(
    [
        pa.field("dataset", pa.string(), nullable=False),
        pa.field("scene", pa.string(), nullable=False),
        pa.field("frame", pa.int64(), nullable=False),
        pa.field("t", pa.float64(), nullable=False),
        pa.field("agent_id", pa.int64(), nullable=False),
        pa.field("agent_type", pa.dictionary(pa.int32(), pa.string()), nullable=False),
        pa.field("controlled", pa.bool_(), nullable=False),
        pa.field("x", pa.float64(), nullable=False),
        pa.field("y", pa.float64(), nullable=False),
        pa.field("x_std", pa.float64(), nullable=False),
        pa.field("y_std", pa.float64(), nullable=False),
        pa.field("fold", pa.int8(), nullable=False),
    ]
)
COLUMNS: tuple[str, ...] = tuple(ARROW_SCHEMA.names)
SORT_KEYS: tuple[str, ...] = ("scene", "frame", "agent_id")


@dataclass
class TrackTable:
    """A canonical track table in memory: the rows (`df`) and the file metadata (`meta`, a JSON-able dict)."""

    df: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def scenes(self) -> list[str]:
        """Scene names in sorted order."""
        return sorted(self.df["scene"].unique().tolist())

    @property
    def grid_hz(self) -> float:
        """The table's grid rate in Hz: frame k is at t = k / grid_hz seconds since the recording's frame 0."""
        return grid_hz_of(self.meta)

    @property
    def test_fold(self) -> int:
        """The held-out fold that the standardisation was not fitted on."""
        return int(self.meta["standardisation"]["test_fold"])

    @property
    def mean(self) -> np.ndarray:
        """Standardisation mean, [x, y], in metres."""
        return np.asarray(self.meta["standardisation"]["mean"], dtype=np.float64)

    @property
    def std(self) -> np.ndarray:
        """Standardisation std, [x, y], in metres."""
        return np.asarray(self.meta["standardisation"]["std"], dtype=np.float64)


def grid_hz_of(meta: dict[str, Any], source: str = "table") -> float:
    """The grid rate recorded in a table's metadata (15 Hz for tables written before the rate was recorded)."""
    hz = meta.get("grid_hz", GRID_HZ)
    if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not np.isfinite(hz) or hz <= 0:
        raise TrajkitError(f"{source}: metadata 'grid_hz' must be a positive number, got {hz!r}")
    return float(hz)


def _string_array(col: pd.Series, typ: pa.DataType) -> pa.Array:
    """A string or dictionary<int32, string> Arrow array from a column (categoricals without a Python loop)."""
    if isinstance(col.dtype, pd.CategoricalDtype):
        codes = pa.array(np.asarray(col.cat.codes, dtype=np.int32))
        cats = pa.array([str(c) for c in col.cat.categories], type=pa.string())
        arr = pa.DictionaryArray.from_arrays(codes, cats)
    else:
        arr = pa.array(col.astype(str).to_numpy(dtype=object), type=pa.string())
        if pa.types.is_dictionary(typ):
            arr = arr.dictionary_encode()
    if pa.types.is_dictionary(typ):
        # Keep only the categories in use, in sorted order, so equal tables give equal bytes.
        values = pa.array(sorted(set(arr.dictionary.take(pa.compute.unique(arr.indices)).to_pylist())),
                          type=pa.string())
        return pa.DictionaryArray.from_arrays(pa.compute.index_in(arr.cast(pa.string()), values), values).cast(typ)
    return arr.cast(pa.string())


def _to_arrow(df: pd.DataFrame) -> pa.Table:
    """Convert a DataFrame with the canonical columns to an Arrow table of exactly ARROW_SCHEMA."""
    arrays = []
    for f in ARROW_SCHEMA:
        col = df[f.name]
        if f.type == pa.string() or pa.types.is_dictionary(f.type):
            arrays.append(_string_array(col, f.type))
        else:
            arrays.append(pa.array(col.to_numpy(), type=f.type))
    return pa.Table.from_arrays(arrays, schema=ARROW_SCHEMA)


def _sort_codes(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(scene code in name order, frame, agent_id) arrays: the canonical sort keys."""
    scene, _ = pd.factorize(df["scene"], sort=True)
    return np.asarray(scene, np.int64), df["frame"].to_numpy(np.int64), df["agent_id"].to_numpy(np.int64)


def is_sorted(scene: np.ndarray, frame: np.ndarray, agent: np.ndarray, strict: bool) -> bool:
    """Whether rows are in canonical order (scene, frame, agent_id; `strict`: no repeated (scene, frame, agent))."""
    ds, df_, da = np.diff(scene), np.diff(frame), np.diff(agent)
    last = da > 0 if strict else da >= 0
    return bool(((ds > 0) | ((ds == 0) & ((df_ > 0) | ((df_ == 0) & last)))).all())


def validate_frame(df: pd.DataFrame, source: str = "table", hz: float = GRID_HZ) -> None:
    """Check that `df` has the canonical columns, types and value ranges (t = frame / `hz`); raise TrajkitError
    naming the column."""
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise TrajkitError(f"{source}: missing column(s) {', '.join(missing)}")
    extra = [c for c in df.columns if c not in COLUMNS]
    if extra:
        raise TrajkitError(f"{source}: unexpected column(s) {', '.join(map(str, extra))}")
    for c in ("frame", "agent_id"):
        if not pd.api.types.is_integer_dtype(df[c]):
            raise TrajkitError(f"{source}: column '{c}' must be int64, got {df[c].dtype}")
    for c in ("t", "x", "y", "x_std", "y_std"):
        if not pd.api.types.is_float_dtype(df[c]):
            raise TrajkitError(f"{source}: column '{c}' must be float64, got {df[c].dtype}")
        if len(df) and not np.isfinite(df[c].to_numpy()).all():
            raise TrajkitError(f"{source}: column '{c}' holds NaN or infinite values")
    if not pd.api.types.is_bool_dtype(df["controlled"]):
        raise TrajkitError(f"{source}: column 'controlled' must be bool, got {df['controlled'].dtype}")
    col = df["agent_type"]
    if isinstance(col.dtype, pd.CategoricalDtype):
        codes = np.unique(np.asarray(col.cat.codes))
        if len(codes) and codes[0] < 0:
            raise TrajkitError(f"{source}: column 'agent_type' holds missing values")
        types = {str(x) for x in col.cat.categories[codes]}
    else:
        types = {str(x) for x in pd.unique(col)}
    unknown = sorted(types - set(AGENT_TYPES))
    if unknown:
        raise TrajkitError(
            f"{source}: column 'agent_type' holds unknown type(s) {unknown}; allowed: {', '.join(AGENT_TYPES)}"
        )
    fold = df["fold"].to_numpy()
    if len(fold) and (fold.min() < 0 or fold.max() >= N_FOLDS):
        raise TrajkitError(f"{source}: column 'fold' must be in 0..{N_FOLDS - 1}")
    if len(df) and not np.allclose(df["t"].to_numpy(), df["frame"].to_numpy() / hz, atol=1e-9):
        raise TrajkitError(f"{source}: column 't' must equal frame / {hz:g} (the grid rate)")
    scene, frame, agent = _sort_codes(df)
    if not is_sorted(scene, frame, agent, strict=False):
        order = np.lexsort((agent, frame, scene))
        scene, frame, agent = scene[order], frame[order], agent[order]
    if not is_sorted(scene, frame, agent, strict=True):
        raise TrajkitError(f"{source}: columns 'scene', 'frame', 'agent_id' have duplicate rows")


def sort_frame(df: pd.DataFrame) -> pd.DataFrame:
    """Return `df` sorted by scene, frame, agent_id with a fresh index and the canonical column order."""
    scene, frame, agent = _sort_codes(df)
    if is_sorted(scene, frame, agent, strict=False):
        out = df.reset_index(drop=True)
    else:
        out = df.iloc[np.lexsort((agent, frame, scene))].reset_index(drop=True)
    return out[list(COLUMNS)]


def write_table(table: TrackTable, path: str | os.PathLike) -> Path:
    """Validate and write `table` as zstd Parquet atomically (temporary file, then rename); return the path.

    Output is deterministic: the same rows and metadata give byte-identical files.
    """
    df = sort_frame(table.df)
    validate_frame(df, str(path), grid_hz_of(table.meta, str(path)))
    meta = dict(table.meta)
    meta["schema_version"] = SCHEMA_VERSION
    arrow = _to_arrow(df)
    arrow = arrow.replace_schema_metadata({METADATA_KEY: json.dumps(meta, sort_keys=True).encode()})
    path = Path(path)
    with atomic_path(path) as tmp:
        pq.write_table(arrow, tmp, compression="zstd", use_dictionary=["dataset", "scene", "agent_type"])
    return path


def open_table(path: str | os.PathLike) -> tuple[pq.ParquetFile, dict[str, Any]]:
    """Open one canonical Parquet file and check its schema and metadata (no rows read): the file and its metadata.
    Refuses, naming the column, a file that does not match."""
    path = Path(path)
    if not path.is_file():
        raise TrajkitError(f"{path}: no such file")
    try:
        pf = pq.ParquetFile(path)
        schema = pf.schema_arrow
    except (pa.ArrowInvalid, OSError) as e:
        raise TrajkitError(f"{path}: not a readable Parquet file ({e})") from None
    raw_meta = (schema.metadata or {}).get(METADATA_KEY)
    if raw_meta is None:
        raise TrajkitError(f"{path}: no '{METADATA_KEY.decode()}' metadata: not a trajkit track table")
    try:
        meta = json.loads(raw_meta)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TrajkitError(f"{path}: corrupt '{METADATA_KEY.decode()}' metadata (not valid JSON: {e})") from None
    if not isinstance(meta, dict):
        raise TrajkitError(f"{path}: corrupt '{METADATA_KEY.decode()}' metadata (not a JSON object)")
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise TrajkitError(
            f"{path}: schema version {meta.get('schema_version')} does not match this trajkit ({SCHEMA_VERSION})"
        )
    for f in ARROW_SCHEMA:
        if f.name not in schema.names:
            raise TrajkitError(f"{path}: missing column '{f.name}'")
        got = schema.field(f.name).type
        if got != f.type:
            raise TrajkitError(f"{path}: column '{f.name}' has type {got}, expected {f.type}")
    extra = [n for n in schema.names if n not in COLUMNS]
    if extra:
        raise TrajkitError(f"{path}: unexpected column(s) {', '.join(extra)}")
    return pf, meta


def frame_of(arrow: pa.Table) -> pd.DataFrame:
    """The DataFrame of (some of) a table's rows as read from Parquet, agent_type as a categorical of AGENT_TYPES."""
    df = arrow.to_pandas()
    df["agent_type"] = df["agent_type"].astype(str).astype(pd.CategoricalDtype(AGENT_TYPES))
    return df


def read_table(path: str | os.PathLike) -> TrackTable:
    """Read and validate one canonical Parquet file; refuse, naming the column, a file that does not match."""
    pf, meta = open_table(path)
    df = frame_of(pq.read_table(path, read_dictionary=["dataset", "scene"]))
    validate_frame(df, str(path), grid_hz_of(meta, str(path)))
    return TrackTable(df=df, meta=meta)


def table_files(folder: str | os.PathLike) -> list[Path]:
    """The canonical Parquet files of a table folder (sorted by name), or the one file given; none is an error."""
    folder = Path(folder)
    if folder.is_file():
        return [folder]
    if not folder.is_dir():
        raise TrajkitError(f"{folder}: no such folder")
    files = sorted(folder.glob("*.parquet"))
    if not files:
        raise TrajkitError(f"{folder}: holds no .parquet track tables (write one with `trajkit run`)")
    return files


def read_tables(folder: str | os.PathLike) -> list[TrackTable]:
    """Read every canonical Parquet file in `folder` (sorted by name); a folder with none is an error."""
    return [read_table(f) for f in table_files(folder)]
