"""Resample irregular per-agent tracks onto a fixed-rate grid (15 Hz by default), vectorised over all agents.

Linear interpolation only inside continuous segments: a gap longer than `max_gap_s` between two samples of an
agent splits its track, and grid points outside a segment are never extrapolated. Grid point k of a scene lies at
t = k / hz, so for a 30 fps source resampled to 15 Hz the output equals every other (even) source frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from trajkit.core.errors import TrajkitError

_EPS = 1e-9


@dataclass(frozen=True)
class ResampleStats:
    """What resampling did: segments found, tracks split at gaps, input samples and output rows."""

    input_samples: int
    segments: int
    splits_at_gaps: int
    output_rows: int
    segments_too_short: int


def resample_arrays(
    key: np.ndarray, t: np.ndarray, values: np.ndarray, hz: float = 15.0, max_gap_s: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, ResampleStats]:
    """Resample samples of many agents at once; `key` (int64) identifies the agent, `t` is in seconds.

    Returns, per output row: the agent key, the grid frame k (t = k / hz), the interpolated values [M, D], and the
    index of the agent's first input sample in its segment (to carry per-agent attributes), plus statistics.
    Rows come sorted by key, then frame. Duplicate (key, t) samples are an error.
    """
    if hz <= 0 or max_gap_s <= 0:
        raise TrajkitError(f"resampling needs hz > 0 and max_gap_s > 0 (got hz={hz}, max_gap_s={max_gap_s})")
    key = np.asarray(key, dtype=np.int64)
    t = np.asarray(t, dtype=np.float64)
    vals = np.asarray(values, dtype=np.float64).reshape(len(t), -1)
    n = len(t)
    if n == 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros((0, vals.shape[1])), z, ResampleStats(0, 0, 0, 0, 0)

    same_key = key[1:] == key[:-1]
    if not ((key[1:] > key[:-1]) | (same_key & (t[1:] >= t[:-1]))).all():
        order = np.lexsort((t, key))
        key, t, vals = key[order], t[order], vals[order]
        same_key = key[1:] == key[:-1]
    else:
        order = None
    same_agent = np.r_[False, same_key]
    dt = np.r_[np.inf, np.diff(t)]
    dup = same_agent & (dt <= 0)
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        raise TrajkitError(f"duplicate sample for agent key {key[i]} at t={t[i]:.6f} s")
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

    # For each query, the last sample of its segment at or before it: one searchsorted over a key that is
    # monotone across segments (segment * C + time since the segment start; rounding is monotone, so order holds).
    dur = t[ends] - t[starts]
    c = float(np.ceil(dur.max())) + 2.0
    src_key = seg * c + (t - t[starts][seg])
    q_key = out_seg * c + (tq - t[starts][out_seg])
    prev = np.searchsorted(src_key, q_key, side="right") - 1
    prev = np.clip(prev, starts[out_seg], ends[out_seg])
    nxt = np.minimum(prev + 1, ends[out_seg])
    span = t[nxt] - t[prev]
    alpha = np.where(span > 0, (tq - t[prev]) / np.where(span > 0, span, 1.0), 0.0)
    alpha = np.clip(alpha, 0.0, 1.0)[:, None]
    out_vals = vals[prev] * (1.0 - alpha) + vals[nxt] * alpha
    first = starts[out_seg]
    out_key = key[first]
    # Two segments of one agent can both touch the same grid point only if their gap is under one grid step.
    keep = np.r_[True, (out_key[1:] != out_key[:-1]) | (k[1:] != k[:-1])]
    if not keep.all():
        out_key, k, out_vals, first = out_key[keep], k[keep], out_vals[keep], first[keep]
    if order is not None:
        first = order[first]
    stats = ResampleStats(
        input_samples=n,
        segments=nseg,
        splits_at_gaps=int(gap.sum()),
        output_rows=len(k),
        segments_too_short=int((counts == 0).sum()),
    )
    return out_key, k.astype(np.int64), out_vals, first, stats


def resample_tracks(
    tracks: pd.DataFrame,
    hz: float = 15.0,
    max_gap_s: float = 0.5,
    keys: tuple[str, ...] = ("scene", "agent_id"),
    values: tuple[str, ...] = ("x", "y"),
) -> tuple[pd.DataFrame, ResampleStats]:
    """DataFrame form of `resample_arrays`: columns `keys`, `t` [s], `values` -> `keys`, `frame`, `t`, `values`."""
    key = tracks.groupby(list(keys), sort=True, observed=True).ngroup().to_numpy(np.int64)
    vals = np.column_stack([tracks[v].to_numpy(np.float64) for v in values]) if len(tracks) else np.zeros((0, 0))
    _, frame, out_vals, first, stats = resample_arrays(key, tracks["t"].to_numpy(), vals, hz, max_gap_s)
    out = {c: tracks[c].to_numpy()[first] for c in keys}
    out["frame"] = frame
    out["t"] = frame / hz
    for j, v in enumerate(values):
        out[v] = out_vals[:, j] if len(frame) else np.zeros(0)
    return pd.DataFrame(out), stats
