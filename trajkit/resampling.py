"""Resample irregular per-agent tracks onto a fixed-rate grid (15 Hz by default), vectorised over all agents.

Linear interpolation only inside continuous segments: a gap longer than `max_gap_s` between two samples of an
agent splits its track, and grid points outside a segment are never extrapolated. Grid point k of a scene lies at
t = k / hz, so for a 30 fps source resampled to 15 Hz the output equals every other (even) source frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from trajkit.errors import TrajkitError

_EPS = 1e-9


@dataclass(frozen=True)
class ResampleStats:
    """What resampling did: segments found, tracks split at gaps, input samples and output rows."""

    input_samples: int
    segments: int
    splits_at_gaps: int
    output_rows: int
    segments_too_short: int


def resample_tracks(
    tracks: pd.DataFrame,
    hz: float = 15.0,
    max_gap_s: float = 0.5,
    keys: tuple[str, ...] = ("scene", "agent_id"),
    values: tuple[str, ...] = ("x", "y"),
) -> tuple[pd.DataFrame, ResampleStats]:
    """Resample `tracks` (columns `keys`, `t` in seconds, `values`) to grid frames `frame = k` at `t = k / hz`.

    Returns a frame with columns `keys`, `frame` (int64), `t` (= frame / hz) and `values`, sorted by keys and
    frame, plus statistics. Duplicate (keys, t) samples are an error: the caller reports them by source line.
    """
    if hz <= 0 or max_gap_s <= 0:
        raise TrajkitError(f"resampling needs hz > 0 and max_gap_s > 0 (got hz={hz}, max_gap_s={max_gap_s})")
    n = len(tracks)
    empty = pd.DataFrame({**{k: tracks[k].iloc[:0] for k in keys}, "frame": np.zeros(0, np.int64),
                          "t": np.zeros(0), **{v: np.zeros(0) for v in values}})
    if n == 0:
        return empty, ResampleStats(0, 0, 0, 0, 0)

    df = tracks.sort_values([*keys, "t"], kind="stable")
    group = df.groupby(list(keys), sort=False, observed=True).ngroup().to_numpy()
    t = df["t"].to_numpy(np.float64)
    vals = np.column_stack([df[v].to_numpy(np.float64) for v in values])

    same_agent = np.r_[False, group[1:] == group[:-1]]
    dt = np.r_[np.inf, np.diff(t)]
    if (same_agent & (dt <= 0)).any():
        i = int(np.flatnonzero(same_agent & (dt <= 0))[0])
        key = ", ".join(f"{k}={df[k].iloc[i]}" for k in keys)
        raise TrajkitError(f"duplicate sample for {key} at t={t[i]:.6f} s")
    gap = same_agent & (dt > max_gap_s + _EPS)
    new_seg = ~same_agent | gap
    seg = np.cumsum(new_seg) - 1
    starts = np.flatnonzero(new_seg)
    ends = np.r_[starts[1:] - 1, n - 1]
    nseg = len(starts)

    kmin = np.ceil(t[starts] * hz - 1e-6).astype(np.int64)
    kmax = np.floor(t[ends] * hz + 1e-6).astype(np.int64)
    counts = np.maximum(kmax - kmin + 1, 0)
    total = int(counts.sum())
    out_seg = np.repeat(np.arange(nseg), counts)
    offsets = np.r_[0, np.cumsum(counts)[:-1]]
    k = kmin[out_seg] + (np.arange(total) - offsets[out_seg])
    tq = k / hz

    # Merge queries into the (segment, t)-sorted samples: for each query, the last sample at or before it.
    all_seg = np.r_[seg, out_seg]
    all_t = np.r_[t, tq]
    is_query = np.r_[np.zeros(n, np.int8), np.ones(total, np.int8)]
    order = np.lexsort((is_query, all_t, all_seg))
    src = np.where(order < n, order, -1)
    last_src = np.maximum.accumulate(src)
    qmask = order >= n
    q_index = order[qmask] - n
    prev = np.empty(total, np.int64)
    prev[q_index] = last_src[qmask]
    prev = np.clip(prev, starts[out_seg], ends[out_seg])
    nxt = np.minimum(prev + 1, ends[out_seg])
    span = t[nxt] - t[prev]
    alpha = np.where(span > 0, (tq - t[prev]) / np.where(span > 0, span, 1.0), 0.0)
    alpha = np.clip(alpha, 0.0, 1.0)[:, None]
    out_vals = vals[prev] * (1.0 - alpha) + vals[nxt] * alpha

    first = starts[out_seg]
    out = {kcol: df[kcol].to_numpy()[first] for kcol in keys}
    out["frame"] = k.astype(np.int64)
    out["t"] = k / hz
    for j, v in enumerate(values):
        out[v] = out_vals[:, j]
    result = pd.DataFrame(out)
    # Two segments of one agent can both touch the same grid point only if they are closer than one grid step,
    # which the gap rule excludes; keep the first to be safe.
    dup = result.duplicated([*keys, "frame"])
    if dup.any():
        result = result[~dup].reset_index(drop=True)
    stats = ResampleStats(
        input_samples=n,
        segments=nseg,
        splits_at_gaps=int(gap.sum()),
        output_rows=len(result),
        segments_too_short=int((counts == 0).sum()),
    )
    return result, stats
