"""Windows read lazily from the tables' Parquet, one scene at a time, for tables larger than memory.

`load_lazy_windows` makes one streaming pass over the files (record batches of `SCAN_BATCH` rows, one scene's rows
held at a time, each scene validated as `read_table` validates a whole table) and keeps only a small index: per
scene its file, row range, agent-code offset and frames; per window what `WindowSet` keeps (row range within its
scene, start frame, fold, agent count). The standardisation comes from the tables' metadata (pooled from per-scene
partial sums, `core.moments`, when tables disagree), never from all rows at once.

A `LazyWindowSet` is a `WindowSet` whose rows stay on disk: `split_windows`, `limit`, `subset` work on the index,
and batches are gathered from a bounded buffer of scenes. When a batch is drawn, the scenes of a group are read,
only the columns windows need (`WINDOW_COLUMNS`), one Parquet row group at a time, into an in-memory `WindowSet`
(`windows._gather` then gathers exactly what the in-memory path gathers), and dropped after the group. Resident
memory is the index, one buffer of at most `buffer_rows` rows (a larger scene is a buffer of its own) and one row
group being decoded, whatever the table's size.

Order of batches: unshuffled, the windows in their order (the in-memory batches, the same tensors). Shuffled
(training), a scene-buffered shuffle, not the in-memory global permutation (except when one buffer holds every
scene: then it is that permutation, and training is the in-memory training): a numpy Generator(seed) permutes the
scenes, the scenes are taken in that order into buffers of at most `buffer_rows` rows, and each buffer's windows
are permuted and cut into batches (a batch may span two buffers). A batch therefore mixes windows of the few scenes
of one buffer only; docs/scaling.md measures what that does to a learning curve.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch

from trajkit.core.errors import TrajkitError
from trajkit.core.moments import Moments
from trajkit.core.ranges import check_range
from trajkit.table.batch import Batch
from trajkit.table.scene_windows import WindowSpec, collect_parts, scene_part
from trajkit.table.schema import (
    AGENT_TYPES,
    GRID_HZ,
    TrackTable,
    frame_of,
    grid_hz_of,
    is_sorted,
    open_table,
    table_files,
    validate_frame,
)
from trajkit.table.windows import WindowRows, WindowSet, data_hash_of, one_rate, shared_stats

WINDOW_COLUMNS: tuple[str, ...] = ("frame", "agent_id", "agent_type", "controlled", "x", "y", "fold")
"""The columns a batch is gathered from: all that is read when a scene is loaded (the projection)."""

SCAN_BATCH = 1 << 16
"""Rows per record batch of the index pass."""

DEFAULT_BUFFER_ROWS = 2_000_000
"""Rows of the scenes loaded at once when drawing batches (about 38 bytes per row in memory, plus one row group)."""

_TYPE_INDEX = {t: i for i, t in enumerate(AGENT_TYPES)}


@dataclass
class SceneIndex:
    """Per-scene facts of a lazy window set: what `windows.WindowRows` tells about scenes, and where each scene's rows
    are (file, row range), without the rows."""

    scene_names: list[str]
    scene_dataset: list[str]
    scene_test_fold: np.ndarray  # int64 per scene code
    scene_folds_by_scene: np.ndarray  # bool per scene code
    file: np.ndarray  # int64 per scene: index into LazyWindowSet.files
    row_lo: np.ndarray  # int64 per scene: first row in its file
    row_hi: np.ndarray  # int64 per scene: one past its last row
    agent_offset: np.ndarray  # int64 per scene: global code of its lowest agent_id (the in-memory path's codes)
    frames: list[np.ndarray]  # per scene: its sorted frames
    nontest: list[np.ndarray]  # per scene: bool per frame, a row outside the scene's test fold
    hz: float = GRID_HZ

    @property
    def n_rows(self) -> np.ndarray:
        """Rows per scene."""
        return self.row_hi - self.row_lo

    def split_frames(self, sc: int, test_fold: bool) -> np.ndarray:
        """The sorted frames of scene `sc` (those with a row outside its test fold when `test_fold`), as
        `WindowRows.split_frames`."""
        return self.frames[sc][self.nontest[sc]] if test_fold else self.frames[sc]


@dataclass
class LazyWindowSet(WindowSet):
    """A WindowSet whose rows stay in the Parquet files: `rows` is a SceneIndex and `row_start`, `row_end` count
    from the first row of the window's scene. Batches are read through a buffer of at most `buffer_rows` rows."""

    files: list[Path] = field(default_factory=list)
    buffer_rows: int = DEFAULT_BUFFER_ROWS

    def batch(self, idx: Sequence[int] | np.ndarray) -> Batch:
        """The windows at positions `idx` as one Batch (reads every scene they touch)."""
        idx = np.asarray(idx, dtype=np.int64)
        return self.load(idx).batch(np.arange(len(idx)))

    def batches(self, batch_size: int = 64, shuffle: bool = False, seed: int = 0) -> Iterator[Batch]:
        """Batches of up to `batch_size` windows: in order, or scene-buffered shuffled by Generator(seed) (module
        docstring); `n_batches(batch_size)` of them either way, all but the last full."""
        check_range("batch_size", batch_size)
        pending: list[Batch] = []
        have = 0
        for group in self.plan(shuffle, seed):
            part, i = self.load(group), 0
            while i < len(group):
                take = min(batch_size - have, len(group) - i)
                pending.append(part.batch(np.arange(i, i + take)))
                have, i = have + take, i + take
                if have == batch_size:
                    yield concat_batches(pending)
                    pending, have = [], 0
        if pending:
            yield concat_batches(pending)

    def parts(self) -> Iterator[WindowSet]:
        """In-memory window sets of these windows, one buffer of scenes at a time, in order."""
        for group in self.plan(False, 0):
            yield self.load(group)

    def plan(self, shuffle: bool, seed: int) -> list[np.ndarray]:
        """Window positions of each buffer, in the order batches draw them (module docstring)."""
        n_rows = self.rows.n_rows
        if not shuffle:  # runs of one scene in window order, gathered greedily into buffers
            cuts = np.flatnonzero(np.diff(self.scene)) + 1
            runs = np.split(np.arange(len(self)), cuts)
            groups: list[np.ndarray] = []
            current: list[np.ndarray] = []
            seen: set[int] = set()
            total = 0
            for run in runs:
                sc = int(self.scene[run[0]])
                extra = 0 if sc in seen else int(n_rows[sc])
                if current and total + extra > self.buffer_rows:
                    groups.append(np.concatenate(current))
                    current, seen, total = [], set(), 0
                    extra = int(n_rows[sc])
                current.append(run)
                seen.add(sc)
                total += extra
            return groups + ([np.concatenate(current)] if current else [])
        rng = np.random.default_rng(seed)
        if int(n_rows[np.unique(self.scene)].sum()) <= self.buffer_rows:  # one buffer: the in-memory permutation
            return [rng.permutation(len(self))]
        order = np.argsort(self.scene, kind="stable")
        scenes, first = np.unique(self.scene[order], return_index=True)
        bounds = np.append(first, len(order))
        groups, members, total = [], [], 0
        for k in rng.permutation(len(scenes)):
            if members and total + int(n_rows[scenes[k]]) > self.buffer_rows:
                groups.append(members)
                members, total = [], 0
            members.append(k)
            total += int(n_rows[scenes[k]])
        if members:
            groups.append(members)
        out = []
        for members in groups:
            pos = np.concatenate([order[bounds[k]: bounds[k + 1]] for k in members])
            out.append(pos[rng.permutation(len(pos))])
        return out

    def load(self, pos: np.ndarray) -> WindowSet:
        """An in-memory WindowSet whose window j is this set's window `pos[j]`, over the rows of their scenes only
        (read from the files now)."""
        scenes = np.unique(self.scene[pos])
        arrays = _read_scenes(self.files, self.rows, scenes)
        sizes = np.array([len(arrays[int(s)]["frame"]) for s in scenes], np.int64)
        start = np.zeros(len(self.rows.scene_names), np.int64)
        start[scenes] = np.cumsum(sizes) - sizes
        cat = {k: np.concatenate([arrays[int(s)][k] for s in scenes] or [np.zeros((0, 2) if k == "xy" else 0)])
               for k in ROW_KEYS}
        r = self.rows
        rows = WindowRows(scene=np.repeat(scenes.astype(np.int32), sizes), frame=cat["frame"], agent=cat["agent"],
                     controlled=cat["controlled"], types=cat["types"], xy=cat["xy"], fold=cat["fold"],
                     scene_names=r.scene_names, scene_dataset=r.scene_dataset, scene_test_fold=r.scene_test_fold,
                     hz=r.hz, scene_folds_by_scene=r.scene_folds_by_scene)
        offset = start[self.scene[pos]]
        return WindowSet(rows=rows, spec=self.spec, row_start=self.row_start[pos] + offset,
                         row_end=self.row_end[pos] + offset, start_frame=self.start_frame[pos],
                         scene=self.scene[pos], fold=self.fold[pos], n_agents=self.n_agents[pos], mean=self.mean,
                         std=self.std, data_hash=self.data_hash, filter_report=dict(self.filter_report))


def concat_batches(parts: Sequence[Batch]) -> Batch:
    """One Batch of the windows of `parts` in order, agents padded to the widest part: the Batch that gathering
    all their windows at once gives (a window's entries do not depend on the other windows of its batch)."""
    if len(parts) == 1:
        return parts[0]
    n = max(int(p.pos.shape[1]) for p in parts)

    def cat(name: str, pad: float | bool | int) -> torch.Tensor:
        """The field `name` of every part, padded along the agent axis with `pad`, concatenated."""
        out = []
        for p in parts:
            t = getattr(p, name)
            if t.shape[1] < n:
                t = torch.cat([t, torch.full((t.shape[0], n - t.shape[1], *t.shape[2:]), pad, dtype=t.dtype)], 1)
            out.append(t)
        return torch.cat(out)

    first = parts[0]
    return Batch(pos=cat("pos", 0.0), mask=cat("mask", False), types=cat("types", 0), target=cat("target", False),
                 robot_pos=torch.cat([p.robot_pos for p in parts]), robot_mask=torch.cat([p.robot_mask for p in parts]),
                 obs_len=first.obs_len, pred_len=first.pred_len, scene=[s for p in parts for s in p.scene],
                 dataset=[d for p in parts for d in p.dataset],
                 start_frame=torch.cat([p.start_frame for p in parts]), agent_id=cat("agent_id", -1), hz=first.hz)


ROW_KEYS = ("frame", "agent", "controlled", "types", "xy", "fold")
"""The `WindowRows` arrays a scene contributes."""


def _columns(table: pa.Table) -> dict[str, np.ndarray]:
    """The `WindowRows` arrays of rows read from Parquet (agent: the raw agent_id), as copies: none keeps the Arrow
    buffers (a row group) alive."""
    types = [np.asarray([_TYPE_INDEX[str(v)] for v in c.dictionary.to_pylist()], np.int64)[c.indices.to_numpy()]
             for c in table.column("agent_type").chunks]
    return {"frame": table.column("frame").to_numpy().astype(np.int64, copy=True),
            "agent": table.column("agent_id").to_numpy().astype(np.int64, copy=True),
            "controlled": table.column("controlled").to_numpy(zero_copy_only=False).astype(bool, copy=True),
            "types": np.concatenate(types) if types else np.zeros(0, np.int64),
            "xy": np.column_stack([table.column("x").to_numpy(), table.column("y").to_numpy()]).astype(np.float32),
            "fold": table.column("fold").to_numpy().astype(np.int8, copy=True)}


def _scene_arrays(pieces: Sequence[dict[str, np.ndarray]], agent_offset: int) -> dict[str, np.ndarray]:
    """One scene's `WindowRows` arrays from the pieces of its rows (sorted by frame, agent_id), agent codes counted from
    `agent_offset` in agent_id order, as the in-memory path numbers them."""
    out = {k: np.concatenate([p[k] for p in pieces]) if len(pieces) > 1 else pieces[0][k] for k in ROW_KEYS}
    _, inverse = np.unique(out["agent"], return_inverse=True)
    out["agent"] = inverse.reshape(-1).astype(np.int64) + agent_offset
    return out


def _read_scenes(files: Sequence[Path], index: SceneIndex, scenes: np.ndarray) -> dict[int, dict[str, np.ndarray]]:
    """The `WindowRows` arrays of `scenes`, read with the projection WINDOW_COLUMNS one row group at a time (a row group
    is dropped before the next is read, so memory holds the scenes' rows and one row group)."""
    out: dict[int, dict[str, np.ndarray]] = {}
    for fi in np.unique(index.file[scenes]):
        pf = pq.ParquetFile(files[int(fi)])
        starts = np.cumsum([0] + [pf.metadata.row_group(g).num_rows for g in range(pf.num_row_groups)])
        mine = [int(s) for s in scenes if index.file[s] == fi]
        need: dict[int, list[int]] = {}
        for s in mine:
            lo, hi = int(index.row_lo[s]), int(index.row_hi[s])
            for g in range(int(np.searchsorted(starts, lo, "right")) - 1, int(np.searchsorted(starts, hi, "left"))):
                need.setdefault(g, []).append(s)
        pieces: dict[int, list[dict[str, np.ndarray]]] = {s: [] for s in mine}
        for g in sorted(need):
            group = pf.read_row_group(g, columns=list(WINDOW_COLUMNS))
            for s in need[g]:
                a = max(int(index.row_lo[s]), int(starts[g])) - int(starts[g])
                b = min(int(index.row_hi[s]), int(starts[g + 1])) - int(starts[g])
                pieces[s].append(_columns(group.slice(a, b - a)))
            del group
        for s in mine:
            out[s] = _scene_arrays(pieces.pop(s), int(index.agent_offset[s]))
    return out


def _scene_runs(pf: pq.ParquetFile) -> Iterator[tuple[int, pa.Table]]:
    """(first row, rows) of each run of one scene name in file order, streamed in record batches of SCAN_BATCH
    rows: only one scene's rows are held at a time. A reader per row group: one reader over the whole file holds
    on to memory as it goes (measured: about 1 MB per batch of four float columns, never released)."""
    pending: list[pa.RecordBatch] = []
    current: str | None = None
    row = start = 0
    batches = (rb for g in range(pf.num_row_groups) for rb in pf.iter_batches(SCAN_BATCH, row_groups=[g]))
    for rb in batches:
        names = rb.column(rb.schema.get_field_index("scene"))
        n = len(rb)
        change = pc.not_equal(names.slice(1), names.slice(0, n - 1)).to_numpy(zero_copy_only=False)
        edges = [0, *(np.flatnonzero(change) + 1).tolist(), n]
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            name = names[a].as_py()
            if current is not None and name != current:
                yield start, pa.Table.from_batches(pending)
                pending, start = [], row + a
            current = name
            pending.append(rb.slice(a, b - a))
        row += n
    if pending:
        yield start, pa.Table.from_batches(pending)


def _scan_file(path: Path, fi: int, spec: WindowSpec) -> tuple[TrackTable, list[dict[str, Any]], Moments]:
    """One file's metadata (as an empty TrackTable), its scenes' records (windows, rows, frames) in the in-memory
    path's scene order (dataset, then scene name), and the partial sums of its non-test positions."""
    pf, meta = open_table(path)
    info = TrackTable(df=pd.DataFrame(), meta=meta)  # the metadata's accessors; no rows
    hz, test_fold = grid_hz_of(meta, str(path)), info.test_fold
    records: list[dict[str, Any]] = []
    moments = Moments.empty(2)
    previous = None
    for lo, table in _scene_runs(pf):
        df = frame_of(table)
        name = str(df["scene"].iloc[0])
        source = f"{path}: scene {name}"
        validate_frame(df, source, hz)
        datasets = df["dataset"].unique()
        if len(datasets) > 1:
            raise TrajkitError(f"{source}: rows of several datasets ({', '.join(map(str, datasets))}) under one name")
        frame, aid, fold = df["frame"].to_numpy(np.int64), df["agent_id"].to_numpy(np.int64), df["fold"].to_numpy()
        if (previous is not None and name <= previous) or not is_sorted(np.zeros(len(df)), frame, aid, strict=True):
            raise TrajkitError(f"{source}: rows not sorted by scene, frame, agent_id (as write_table writes them); "
                               "read it without --lazy, or write it again with trajkit")
        previous = name
        arrays = _scene_arrays([_columns(table)], 0)
        one = WindowRows(scene=np.zeros(len(df), np.int32), frame=frame, agent=arrays["agent"],
                    controlled=arrays["controlled"], types=arrays["types"], xy=arrays["xy"], fold=arrays["fold"],
                    scene_names=[name], scene_dataset=[str(datasets[0])], scene_test_fold=np.array([test_fold]),
                    hz=hz)
        part = scene_part(one, 0, len(df), 0, spec)
        frames = np.unique(frame)
        held = fold != test_fold
        xy = df[["x", "y"]].to_numpy(np.float64)
        moments = moments + Moments.of(xy[held])
        records.append({"name": name, "dataset": str(datasets[0]), "file": fi, "lo": lo, "hi": lo + len(df),
                        "n_agents": int(arrays["agent"].max()) + 1, "part": part, "frames": frames,
                        "nontest": np.isin(frames, frame[held]), "test_fold": test_fold,
                        "by_scene": meta.get("folds") == "scenes"})
    if not records:
        raise TrajkitError(f"{path}: holds no rows")
    records.sort(key=lambda r: (r["dataset"], r["name"]))
    return info, records, moments


def load_lazy_windows(data: str | Path, spec: WindowSpec, buffer_rows: int = DEFAULT_BUFFER_ROWS) -> LazyWindowSet:
    """The windows of `spec` in the table folder `data` (or one Parquet file), indexed in one streaming pass and
    read lazily: the windows, statistics and data hash of `load_windows`, without holding the rows."""
    spec.check()
    if buffer_rows < 1:
        raise TrajkitError(f"buffer_rows must be at least 1 row, got {buffer_rows}")
    files = table_files(data)
    infos, records, moments = [], [], Moments.empty(2)
    for fi, path in enumerate(files):
        info, recs, m = _scan_file(path, fi, spec)
        infos.append(info)
        records += recs
        moments = moments + m
    hz = one_rate([t.grid_hz for t in infos])
    counts = np.array([r["n_agents"] for r in records], np.int64)
    parts = []
    for code, r in enumerate(records):
        r["part"]["scene"][:] = code
        parts.append(r["part"])
    cat, report = collect_parts(parts, spec, hz, str(data))
    index = SceneIndex(scene_names=[r["name"] for r in records], scene_dataset=[r["dataset"] for r in records],
                       scene_test_fold=np.array([r["test_fold"] for r in records], np.int64),
                       scene_folds_by_scene=np.array([r["by_scene"] for r in records], bool),
                       file=np.array([r["file"] for r in records], np.int64),
                       row_lo=np.array([r["lo"] for r in records], np.int64),
                       row_hi=np.array([r["hi"] for r in records], np.int64),
                       agent_offset=np.cumsum(counts) - counts, frames=[r["frames"] for r in records],
                       nontest=[r["nontest"] for r in records], hz=hz)
    stats = shared_stats([t.mean for t in infos], [t.std for t in infos])
    if stats is None:  # tables that disagree: pooled over their non-test rows, from per-scene partial sums
        std = moments.std()
        stats = (moments.mean, np.where(std > 1e-12, std, 1.0))
    return LazyWindowSet(rows=index, spec=spec, row_start=cat["r0"], row_end=cat["r1"], start_frame=cat["start"],
                         scene=cat["scene"], fold=cat["fold"], n_agents=cat["n_agents"], mean=stats[0],
                         std=stats[1], data_hash=data_hash_of(files), filter_report=report, files=list(files),
                         buffer_rows=int(buffer_rows))

