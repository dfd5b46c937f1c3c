"""Windows from canonical track tables: `obs_len + pred_len` consecutive grid steps of one scene, inside one fold.

Lengths are in steps of the tables' grid (`TrackTable.grid_hz`, 15 Hz unless the spec said otherwise); every table of
one window set has the same rate, and the batches carry it (`Batch.hz`) for every metre-per-second conversion.

Data flow: TrackTable(s) -> `build_windows` (vectorised, per scene) -> `WindowSet` -> `split_windows` (test fold from
the table metadata; validation a held-out time block at the end of each scene's other folds, with a gap of one window
length before it) -> `WindowSet.batches()` -> `trajkit.table.batch.Batch`. Rows are kept once, in one set of flat
arrays; a window is a row range, and a batch gathers its rows with numpy indexing (no Python loop over rows). A window
never spans a frame at which its scene has no rows (the SDD pipeline drops whole frames in which excluded types
appear, so an empty frame is a break).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.table.batch import Batch, choose_controlled, target_rule
from trajkit.table.scene_windows import WindowSpec, collect_parts, scene_part
from trajkit.table.schema import AGENT_TYPES, GRID_HZ, N_FOLDS, TrackTable, read_tables, table_files

HORIZONS: dict[int, int] = {8: 12, 12: 20, 20: 32}
"""The paper's horizon pairs, pred_len -> obs_len (at 15 Hz: 0.53/0.8/1.33 s predicted from 0.8/1.33/2.13 s
observed)."""


def spec_for_horizon(pred_len: int, stride: int = 1) -> WindowSpec:
    """The paper's WindowSpec for a prediction horizon of 8, 12 or 20 steps."""
    if pred_len not in HORIZONS:
        raise TrajkitError(f"horizon {pred_len} is not one of the paper's ({', '.join(map(str, HORIZONS))})")
    return WindowSpec(obs_len=HORIZONS[pred_len], pred_len=pred_len, stride=stride)


@dataclass
class WindowRows:
    """All rows of all tables, sorted by (scene code, frame, agent_id), as flat numpy arrays."""

    scene: np.ndarray  # int32 scene code (index into scene_names)
    frame: np.ndarray  # int64
    agent: np.ndarray  # int64 global agent code (unique over tables and scenes)
    controlled: np.ndarray  # bool
    types: np.ndarray  # int64 index into AGENT_TYPES
    xy: np.ndarray  # float32 [R, 2] metres
    fold: np.ndarray  # int8
    scene_names: list[str]
    scene_dataset: list[str]
    scene_test_fold: np.ndarray  # int per scene code
    hz: float = GRID_HZ  # the grid rate of every table
    scene_folds_by_scene: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # per scene code

    @property
    def n_agent_codes(self) -> int:
        """Number of global agent codes (codes are 0..n-1), cached."""
        if not hasattr(self, "_n_codes"):
            self._n_codes = int(self.agent.max()) + 1 if len(self.agent) else 1
        return self._n_codes

    def split_frames(self, sc: int, test_fold: bool) -> np.ndarray:
        """The sorted frames of scene `sc` (those of its rows outside its test fold when `test_fold`), from which
        `split_windows` cuts the validation block."""
        if not hasattr(self, "_bounds"):
            self._bounds = np.searchsorted(self.scene, np.arange(len(self.scene_names) + 1))
        lo, hi = int(self._bounds[sc]), int(self._bounds[sc + 1])
        keep = self.fold[lo:hi] != self.scene_test_fold[sc] if test_fold else slice(None)
        return np.unique(self.frame[lo:hi][keep])


@dataclass
class WindowSet:
    """A set of windows over shared rows; yields Batch objects. Cheap to subset (rows are shared, not copied)."""

    rows: WindowRows
    spec: WindowSpec
    row_start: np.ndarray  # int64 [W] first row of the window
    row_end: np.ndarray  # int64 [W] one past the last row
    start_frame: np.ndarray  # int64 [W]
    scene: np.ndarray  # int32 [W] scene code
    fold: np.ndarray  # int8 [W]
    n_agents: np.ndarray  # int32 [W] non-controlled agents present in the observed steps
    mean: np.ndarray = field(default_factory=lambda: np.zeros(2))
    std: np.ndarray = field(default_factory=lambda: np.ones(2))
    data_hash: str = ""
    filter_report: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(len(self.row_start))

    @property
    def hz(self) -> float:
        """The grid rate of the windows' tables (Hz): step k of a window is k / hz seconds after its start."""
        return self.rows.hz

    @property
    def stats(self) -> dict[str, list[float]]:
        """Standardisation statistics of the tables (fitted on their non-test folds), metres."""
        return {"mean": [float(v) for v in self.mean], "std": [float(v) for v in self.std]}

    @property
    def datasets(self) -> list[str]:
        """Dataset names present, sorted."""
        return sorted({self.rows.scene_dataset[s] for s in np.unique(self.scene)})

    def subset(self, idx: np.ndarray) -> WindowSet:
        """The windows at positions `idx` (a view on the same rows; a subclass's own fields are kept)."""
        idx = np.asarray(idx, dtype=np.int64)
        return replace(self, row_start=self.row_start[idx], row_end=self.row_end[idx],
                       start_frame=self.start_frame[idx], scene=self.scene[idx], fold=self.fold[idx],
                       n_agents=self.n_agents[idx], filter_report=dict(self.filter_report))

    def parts(self) -> Iterator[WindowSet]:
        """In-memory window sets that together hold these windows, for statistics over their rows: this one."""
        yield self

    def where_dataset(self, dataset: str) -> WindowSet:
        """The windows of one dataset."""
        names = np.asarray(self.rows.scene_dataset, dtype=object)
        return self.subset(np.flatnonzero(names[self.scene] == dataset))

    def limit(self, n: int | None, seed: int = 0) -> WindowSet:
        """At most `n` windows, drawn by a seeded permutation (kept in their original order); all when n is None."""
        if n is None or n >= len(self):
            return self
        rng = np.random.default_rng(seed)
        return self.subset(np.sort(rng.permutation(len(self))[:n]))

    def batch(self, idx: Sequence[int] | np.ndarray) -> Batch:
        """Gather the windows at positions `idx` into one padded Batch (vectorised over all their rows)."""
        return _gather(self, np.asarray(idx, dtype=np.int64))

    def batches(self, batch_size: int = 64, shuffle: bool = False, seed: int = 0) -> Iterator[Batch]:
        """Yield Batch objects of up to `batch_size` windows; shuffled by a numpy Generator(seed) when asked."""
        check_range("batch_size", batch_size)
        order = np.random.default_rng(seed).permutation(len(self)) if shuffle else np.arange(len(self))
        for i in range(0, len(order), batch_size):
            yield self.batch(order[i : i + batch_size])

    def n_batches(self, batch_size: int) -> int:
        """How many batches `batches(batch_size)` yields."""
        return math.ceil(len(self) / check_range("batch_size", batch_size))


def _gather(ws: WindowSet, idx: np.ndarray) -> Batch:
    """Build the Batch of windows `idx`: positions, masks, types, targets, and the controlled agent's path."""
    spec, rows = ws.spec, ws.rows
    b = len(idx)
    t_len, obs = spec.total, spec.obs_len
    r0, r1 = ws.row_start[idx], ws.row_end[idx]
    lengths = r1 - r0
    wid = np.repeat(np.arange(b), lengths)
    first = np.repeat(np.cumsum(lengths) - lengths, lengths)
    ridx = np.arange(int(lengths.sum()), dtype=np.int64) - first + np.repeat(r0, lengths)
    step = rows.frame[ridx] - np.repeat(ws.start_frame[idx], lengths)
    ctrl = rows.controlled[ridx]

    robot_pos = np.zeros((b, t_len, 2), np.float32)
    robot_mask = np.zeros((b, t_len), bool)
    robot_row = np.zeros(len(ridx), bool)
    if ctrl.any():
        chosen = choose_controlled(wid, step, rows.agent[ridx], ctrl, rows.xy[ridx], b, obs)
        robot_row = ctrl & (rows.agent[ridx] == chosen[wid])
        robot_pos[wid[robot_row], step[robot_row]] = rows.xy[ridx[robot_row]]
        robot_mask[wid[robot_row], step[robot_row]] = True

    # every other agent, other controlled agents included (as neighbours that are never prediction targets)
    nc = ~robot_row
    wid, step, ridx = wid[nc], step[nc], ridx[nc]
    n_codes = rows.n_agent_codes
    key = wid.astype(np.int64) * n_codes + rows.agent[ridx]
    # the window's agents are those present in an observed step (decided by the past alone)
    obs_keys = np.unique(key[step < obs])
    pos_in = np.searchsorted(obs_keys, key)
    found = pos_in < len(obs_keys)
    found[found] = obs_keys[pos_in[found]] == key[found]
    wid, step, ridx, pos_in = wid[found], step[found], ridx[found], pos_in[found]
    key_wid = obs_keys // n_codes
    first_of_w = np.searchsorted(key_wid, np.arange(b))
    counts = np.bincount(key_wid, minlength=b)
    n_max = max(int(counts.max()) if b else 0, 1)
    local = pos_in - first_of_w[wid]

    pos = np.zeros((b, n_max, t_len, 2), np.float32)
    mask = np.zeros((b, n_max, t_len), bool)
    types = np.zeros((b, n_max), np.int64)
    agent_id = np.full((b, n_max), -1, np.int64)
    pos[wid, local, step] = rows.xy[ridx]
    mask[wid, local, step] = True
    types[wid, local] = rows.types[ridx]
    agent_id[wid, local] = rows.agent[ridx]
    is_ctrl = np.zeros((b, n_max), bool)
    is_ctrl[wid, local] = rows.controlled[ridx]
    n_obs = mask[:, :, :obs].sum(axis=2)
    target = target_rule(n_obs, mask[:, :, obs - 1], obs) & ~is_ctrl
    if spec.full_presence:
        target &= mask.all(axis=2)
    return Batch(
        pos=torch.from_numpy(pos),
        mask=torch.from_numpy(mask),
        types=torch.from_numpy(types),
        target=torch.from_numpy(target),
        robot_pos=torch.from_numpy(robot_pos),
        robot_mask=torch.from_numpy(robot_mask),
        obs_len=obs,
        pred_len=spec.pred_len,
        scene=[rows.scene_names[s] for s in ws.scene[idx]],
        dataset=[rows.scene_dataset[s] for s in ws.scene[idx]],
        start_frame=torch.from_numpy(ws.start_frame[idx].copy()),
        agent_id=torch.from_numpy(agent_id),
        hz=rows.hz,
    )


def _flatten(tables: Sequence[TrackTable]) -> WindowRows:
    """Concatenate the tables' rows into flat arrays with global scene and agent codes."""
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("scene", "frame", "agent", "controlled", "types", "xy", "fold")
    }
    names: list[str] = []
    datasets: list[str] = []
    test_folds: list[int] = []
    by_scene: list[bool] = []
    hz = one_rate([t.grid_hz for t in tables])
    agent_offset = 0
    type_index = {t: i for i, t in enumerate(AGENT_TYPES)}
    for table in tables:
        df = table.df
        test_fold = table.test_fold
        dcode, dnames = pd.factorize(df["dataset"], sort=True)
        scode, snames = pd.factorize(df["scene"], sort=True)
        codes, uniq = _factorize_sorted(np.asarray(dcode, np.int64) * max(len(snames), 1) + scode)
        for u in uniq:
            names.append(str(snames[u % max(len(snames), 1)]))
            datasets.append(str(dnames[u // max(len(snames), 1)]))
            test_folds.append(test_fold)
            by_scene.append(table.meta.get("folds") == "scenes")
        scene = codes.astype(np.int32) + (len(names) - len(uniq))
        frame = df["frame"].to_numpy(np.int64)
        aid = df["agent_id"].to_numpy(np.int64)
        # agent code unique per (table, scene, agent_id)
        akey = scene.astype(np.int64) * (int(aid.max()) + 1 if len(aid) else 1) + aid
        acodes, _ = _factorize_sorted(akey)
        order = np.lexsort((aid, frame, scene))
        parts["scene"].append(scene[order])
        parts["frame"].append(frame[order])
        parts["agent"].append(acodes[order] + agent_offset)
        parts["controlled"].append(df["controlled"].to_numpy(bool)[order])
        tcode, tnames = pd.factorize(df["agent_type"])
        parts["types"].append(np.asarray([type_index[str(t)] for t in tnames], np.int64)[tcode][order])
        parts["xy"].append(df[["x", "y"]].to_numpy(np.float32)[order])
        parts["fold"].append(df["fold"].to_numpy(np.int8)[order])
        agent_offset += int(acodes.max()) + 1 if len(acodes) else 0
    cat = {k: (np.concatenate(v) if v else np.zeros((0, 2) if k == "xy" else 0)) for k, v in parts.items()}
    return WindowRows(
        scene=cat["scene"].astype(np.int32),
        frame=cat["frame"].astype(np.int64),
        agent=cat["agent"].astype(np.int64),
        controlled=cat["controlled"].astype(bool),
        types=cat["types"].astype(np.int64),
        xy=cat["xy"].astype(np.float32),
        fold=cat["fold"].astype(np.int8),
        scene_names=names,
        scene_dataset=datasets,
        scene_test_fold=np.asarray(test_folds, dtype=np.int64),
        hz=hz,
        scene_folds_by_scene=np.asarray(by_scene, dtype=bool),
    )


def one_rate(rates: Sequence[float]) -> float:
    """The one grid rate of the tables of a window set (GRID_HZ for none); different rates are an error."""
    uniq = sorted(set(rates))
    if len(uniq) > 1:
        raise TrajkitError(f"tables on different grid rates ({', '.join(f'{r:g} Hz' for r in uniq)}) cannot be "
                           "mixed in one window set: resample them to one rate with the spec's [stages] hz")
    return uniq[0] if uniq else GRID_HZ


def _factorize_sorted(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Codes and sorted unique values (np.unique with inverse), as a deterministic factorisation."""
    uniq, inv = np.unique(values, return_inverse=True)
    return inv.reshape(-1), uniq


def shared_stats(means: Sequence[np.ndarray], stds: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    """The tables' recorded standardisation when they all agree (np.allclose), else None (pool their rows)."""
    if all(np.allclose(m, means[0]) for m in means) and all(np.allclose(s, stds[0]) for s in stds):
        return means[0], stds[0]
    return None


def _pooled_stats(tables: Sequence[TrackTable]) -> tuple[np.ndarray, np.ndarray]:
    """The tables' standardisation statistics: shared ones as they are, differing ones pooled over non-test rows."""
    shared = shared_stats([t.mean for t in tables], [t.std for t in tables])
    if shared is not None:
        return shared
    xy = np.concatenate([t.df.loc[t.df["fold"].to_numpy() != t.test_fold, ["x", "y"]].to_numpy() for t in tables])
    std = xy.std(axis=0)
    return xy.mean(axis=0), np.where(std > 1e-12, std, 1.0)


def data_hash_of(paths: Sequence[str | Path]) -> str:
    """SHA-256 over the bytes of the given table files (sorted by name): the identity of a training data set."""
    h = hashlib.sha256()
    for p in sorted(Path(x) for x in paths):
        h.update(p.name.encode())
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def build_windows(tables: Sequence[TrackTable], spec: WindowSpec, data_hash: str = "", source: str = "data"
                  ) -> WindowSet:
    """Cut every window of `spec` from `tables` (all folds); when none remain, say which filter removed them."""
    spec.check()
    if not tables:
        raise TrajkitError(f"{source}: no track tables")
    rows = _flatten(tables)
    n_scenes = len(rows.scene_names)
    bounds = np.searchsorted(rows.scene, np.arange(n_scenes + 1))
    parts = [scene_part(rows, int(bounds[s]), int(bounds[s + 1]), s, spec) for s in range(n_scenes)]
    cat, report = collect_parts(parts, spec, rows.hz, source)
    mean, std = _pooled_stats(tables)
    return WindowSet(rows=rows, spec=spec, row_start=cat["r0"], row_end=cat["r1"], start_frame=cat["start"],
                     scene=cat["scene"], fold=cat["fold"], n_agents=cat["n_agents"], mean=mean, std=std,
                     data_hash=data_hash, filter_report=report)


@dataclass
class Splits:
    """Train, validation and test windows, and the windows dropped in the gap between train and validation."""

    train: WindowSet
    val: WindowSet
    test: WindowSet
    gap: int = 0


VAL_FRACTION = 0.2
"""The validation block: this fraction of each scene's non-test frames, at their end."""


def split_windows(ws: WindowSet, val_fraction: float = VAL_FRACTION, test_fold: bool = True) -> Splits:
    """Test windows are those in each table's test fold. Validation is a held-out time block per scene: the
    windows that start in the last `val_fraction` of the scene's non-test frames. Training windows end at least one
    window length before that block begins, so no training window shares a frame with a validation window (a
    stride-1 random split would validate on near-copies of training windows). Windows in the gap are dropped.
    With `test_fold=False` no window is a test window (protocols that hold out whole scenes instead). In a table
    whose folds are whole scenes (`[stages] folds = "scenes"`), validation is the fold before the test fold."""
    rows = ws.rows
    is_test = ws.fold == rows.scene_test_fold[ws.scene] if test_fold else np.zeros(len(ws), bool)
    by_scene = (rows.scene_folds_by_scene[ws.scene] if test_fold and len(rows.scene_folds_by_scene)
                else np.zeros(len(ws), bool))  # without a test fold, every scene gets the time-block validation
    if by_scene.any():
        val_fold = (rows.scene_test_fold[ws.scene] - 1) % N_FOLDS
        is_val_s = by_scene & ~is_test & (ws.fold == val_fold)
        is_train_s = by_scene & ~is_test & ~is_val_s
    else:
        is_val_s = is_train_s = np.zeros(len(ws), bool)
    cutoff = np.full(len(rows.scene_names), np.iinfo(np.int64).max, np.int64)
    for sc in np.unique(ws.scene[~is_test & ~by_scene]):
        frames = rows.split_frames(int(sc), test_fold)
        if len(frames):
            cutoff[sc] = frames[min(int(np.floor((1.0 - val_fraction) * len(frames))), len(frames) - 1)]
    c = cutoff[ws.scene]
    end = ws.start_frame + ws.spec.total - 1
    is_val = (~is_test & ~by_scene & (ws.start_frame >= c)) | is_val_s
    is_train = (~is_test & ~by_scene & (end < c - ws.spec.total)) | is_train_s
    gap = int((~is_test & ~is_val & ~is_train).sum())
    return Splits(train=ws.subset(np.flatnonzero(is_train)), val=ws.subset(np.flatnonzero(is_val)),
                  test=ws.subset(np.flatnonzero(is_test)), gap=gap)


def load_windows(data: str | Path, spec: WindowSpec) -> WindowSet:
    """Read every table in the folder `data` (or one Parquet file) and cut the windows of `spec`."""
    tables = read_tables(data)
    return build_windows(tables, spec, data_hash=data_hash_of(table_files(data)), source=str(data))
