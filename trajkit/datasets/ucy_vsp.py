"""The UCY spline annotation format (`annotation.vsp` of crowds-by-example, Lerner et al. 2007), and its sampling into
per-person positions.

Layout: the first line gives the number of splines; each spline is a line giving its number of control points, then one
`x y frame gaze` line per control point. Anything from ` - ` on is a comment (`9 - Num of control points`, `247.0 17.0 0
101.5 - (2D point, m_id)`). Blank lines are ignored. `x, y` are pixels with (0, 0) at the centre of the 720x576 frame, y
growing upwards (the fitted pixel->world transforms have a positive y scale); `frame` is a 25 fps video frame; `gaze`
(the head direction, degrees) is not used. Between two control points a person moves linearly, so `densify` gives one
sample per video frame from the first control point to the last, and `sample_grid` the same positions at a grid's points
only (what the reader uses). Person ids are the spline's position in the file, from 1 (as in the benchmark's
`students001.txt`).

Clean files take one pandas C parse (the comments cut off as `#` comments); only a refused file is scanned line by line,
to name the line at fault: a wrong count of control points or splines, a field count other than 4, a non-numeric,
non-finite or non-integer value, a frame not after the previous control point's."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pandas as pd

from trajkit.core.errors import BadLineError, TrajkitError

FIELDS = ("x", "y", "frame", "gaze")


@dataclass
class Splines:
    """The control points of one vsp file, in file order: spline index (from 0), pixels, video frame."""

    spline: np.ndarray  # int64
    u: np.ndarray
    v: np.ndarray
    frame: np.ndarray  # int64
    n_splines: int
    lines: int  # non-blank lines

    def __len__(self) -> int:
        return len(self.frame)


def _fast(raw: bytes) -> Splines | None:
    """One typed pandas parse of a clean file; None where anything is off (the line scan then names it)."""
    if b"#" in raw:
        return None
    end = raw.find(b"\n")
    if len(raw[: end if end >= 0 else len(raw)].split(b" - ", 1)[0].split()) != 1:
        return None
    try:
        a = pd.read_csv(io.BytesIO(raw.replace(b" - ", b" #")), sep=r"\s+", header=None, names=range(5),
                        index_col=False, comment="#", dtype=np.float64, engine="c").to_numpy()
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return None
    if len(a) == 0 or not np.isnan(a[:, 4]).all():
        return None
    head = np.isnan(a[:, 1])  # the spline-count line and the control-point-count lines
    if not head[0] or not (np.isnan(a[head, 2]).all() and np.isnan(a[head, 3]).all()):
        return None
    pts = a[~head, :4]
    if not np.isfinite(pts).all():
        return None
    idx = np.flatnonzero(head)
    follow = np.diff(np.r_[idx[1:], len(a)]) - 1  # control points after each count line
    counts = a[idx[1:], 0]
    if a[0, 0] != len(idx) - 1 or not (counts == follow).all() or (follow < 1).any():
        return None
    frame = pts[:, 2]
    if (frame < 0).any() or (frame != np.round(frame)).any():
        return None
    spline = np.repeat(np.arange(len(follow), dtype=np.int64), follow)
    if (np.diff(frame)[spline[1:] == spline[:-1]] <= 0).any():
        return None
    return Splines(spline=spline, u=pts[:, 0].copy(), v=pts[:, 1].copy(), frame=frame.astype(np.int64),
                   n_splines=len(follow), lines=len(a))


def _count(path: str, lineno: int, tok: list[str], what: str, least: int) -> int:
    """A count line's one integer (at least `least`)."""
    if len(tok) != 1:
        raise BadLineError(path, lineno, f"expected {what} (one number), got {len(tok)} fields")
    try:
        n = float(tok[0])
    except ValueError:
        raise BadLineError(path, lineno, f"non-numeric {what} {tok[0]!r}") from None
    if not np.isfinite(n) or n != int(n) or n < least:
        raise BadLineError(path, lineno, f"{what} must be an integer >= {least}, got {tok[0]!r}")
    return int(n)


def numeric_fields(path: str, lineno: int, tok: list[str], names: tuple[str, ...]) -> list[float]:
    """The fields `tok` of one whitespace-separated line as floats, one per name; a wrong count or a non-numeric
    or non-finite field is a BadLineError naming the file, line and field (the ETH/UCY text formats share it)."""
    if len(tok) != len(names):
        raise BadLineError(path, lineno, f"expected {len(names)} fields ({' '.join(names)}), got {len(tok)}")
    vals = []
    for name, s in zip(names, tok, strict=True):
        try:
            f = float(s)
        except ValueError:
            raise BadLineError(path, lineno, f"non-numeric {name} {s!r}") from None
        if not np.isfinite(f):
            raise BadLineError(path, lineno, f"non-finite {name} {s!r}")
        vals.append(f)
    return vals


def _point(path: str, lineno: int, tok: list[str]) -> tuple[float, float, float]:
    """One control point line's x, y and frame (gaze checked, not kept)."""
    vals = numeric_fields(path, lineno, tok, FIELDS)
    if vals[2] != int(vals[2]) or vals[2] < 0:
        raise BadLineError(path, lineno, f"frame {tok[2]!r} is not a video frame number (an integer >= 0)")
    return vals[0], vals[1], vals[2]


def _slow(raw: bytes, path: str) -> Splines:
    """Line-by-line parse naming the first line at fault (the authority: the fast path only ever defers to it)."""
    rows = []
    for lineno, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), start=1):
        tok = line.split(" - ", 1)[0].split()
        if tok:
            rows.append((lineno, tok))
    if not rows:
        raise TrajkitError(f"{path}: empty file (its first line gives the number of splines)")
    n = _count(path, rows[0][0], rows[0][1], "the number of splines", 0)
    spline, u, v, frame = [], [], [], []
    pos, count_at, k = 1, rows[0][0], 0  # the line of the current spline's count, and that count
    for s in range(1, n + 1):
        if pos >= len(rows):
            raise BadLineError(path, rows[0][0], f"declares {n} splines, the file holds {s - 1}")
        at, tok = rows[pos]
        if len(tok) == len(FIELDS) and s > 1:  # the previous count is too small
            raise BadLineError(path, count_at, f"spline {s - 1} declares {k} control points, but more follow "
                                               f"(line {at} is a control point where the count of spline {s} is due)")
        k = _count(path, at, tok, f"the number of control points of spline {s}", 1)
        count_at, pos = at, pos + 1
        for j in range(k):
            if pos >= len(rows) or len(rows[pos][1]) == 1:
                nxt = f"line {rows[pos][0]} starts another spline" if pos < len(rows) else "the file ends"
                raise BadLineError(path, count_at, f"spline {s} declares {k} control points, but only {j} follow "
                                                   f"({nxt})")
            at, tok = rows[pos]
            x, y, f = _point(path, at, tok)
            if j and f <= frame[-1]:
                raise BadLineError(path, at, f"frame {int(f)} does not follow the previous control point's "
                                             f"frame {frame[-1]} of spline {s}")
            spline.append(s - 1), u.append(x), v.append(y), frame.append(int(f))
            pos += 1
    if pos < len(rows):
        at, tok = rows[pos]
        if len(tok) == len(FIELDS) and n:
            raise BadLineError(path, count_at, f"spline {n} declares {k} control points, but more follow "
                                               f"(line {at})")
        raise BadLineError(path, at, f"more splines than the {n} the first line (line {rows[0][0]}) declares")
    return Splines(spline=np.asarray(spline, np.int64), u=np.asarray(u, np.float64), v=np.asarray(v, np.float64),
                   frame=np.asarray(frame, np.int64), n_splines=n, lines=len(rows))


def parse_vsp(raw: bytes, path: str) -> Splines:
    """The control points of a vsp file's bytes; any malformed line is a BadLineError naming `path` and the line."""
    fast = _fast(raw) if raw.strip() else None
    return fast if fast is not None else _slow(raw, path)


def densify(sp: Splines, u: np.ndarray | None = None, v: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-person samples at every video frame from the first control point to the last, moving linearly
    between control points: (person id from 1, frame, u, v), sorted by person then frame. `u, v` replace the
    control points' own coordinates (e.g. already in metres: an affine map commutes with linear interpolation).

    Vectorised, no sort: control point j owns the frames from its own up to the next one's (the last point of a
    spline only its own), so every column is one np.repeat of per-point values plus the frame offset times the
    per-point slope."""
    u = sp.u if u is None else u
    v = sp.v if v is None else v
    n = len(sp)
    if n == 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0), np.zeros(0)
    last = np.empty(n, bool)
    np.not_equal(sp.spline[1:], sp.spline[:-1], out=last[:-1])
    last[-1] = True
    own = np.ones(n, np.int64)
    np.subtract(sp.frame[1:], sp.frame[:-1], out=own[:-1])
    own[last] = 1
    nxt = np.arange(1, n + 1)
    nxt[last] -= 1  # the last point of a spline is its own next: slope 0
    off = np.arange(int(own.sum()), dtype=np.float64)
    off -= np.repeat((np.cumsum(own) - own).astype(np.float64), own)  # frames since the owning control point
    cols = []
    for c in (u, v):
        out = np.repeat((c[nxt] - c) / own, own)
        out *= off
        out += np.repeat(c, own)
        cols.append(out)
    frame = np.repeat(sp.frame, own)
    frame += off.astype(np.int64)
    return np.repeat(sp.spline + 1, own), frame, cols[0], cols[1]


def sample_grid(sp: Splines, step: float, u: np.ndarray | None = None, v: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each spline at the grid points inside its span, moving linearly between control points: (person id from 1,
    grid index k, u, v), sorted by person then k. Grid point k lies at video frame k * `step` (step = video fps /
    grid rate, any positive number). The same positions as `densify` then linear resampling onto the grid, without
    making the samples in between (a tenth of them at 2.5 Hz): one searchsorted finds each grid point's segment."""
    u = sp.u if u is None else u
    v = sp.v if v is None else v
    n = len(sp)
    if n == 0 or not step > 0:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0), np.zeros(0)
    first = np.r_[True, sp.spline[1:] != sp.spline[:-1]]
    starts = np.flatnonzero(first)
    ends = np.r_[starts[1:] - 1, n - 1]
    f = sp.frame.astype(np.float64)
    kmin = np.ceil(f[starts] / step - 1e-9).astype(np.int64)
    kmax = np.floor(f[ends] / step + 1e-9).astype(np.int64)
    counts = np.maximum(kmax - kmin + 1, 0)
    seg = np.repeat(np.arange(len(starts)), counts)
    k = np.arange(int(counts.sum()), dtype=np.int64)
    k += np.repeat(kmin - (np.cumsum(counts) - counts), counts)
    q = np.minimum(np.maximum(k * step, f[starts][seg]), f[ends][seg])  # frames (within the span: rounding)
    c = float(f.max()) + 2.0  # spline-major key, monotone: frames grow within a spline
    person = sp.spline[starts][seg]
    prev = np.searchsorted(sp.spline * c + f, person * c + q, side="right") - 1
    prev = np.clip(prev, starts[seg], ends[seg])
    nxt = np.minimum(prev + 1, ends[seg])
    span = f[nxt] - f[prev]
    alpha = np.divide(q - f[prev], span, out=np.zeros_like(q), where=span > 0)
    cols = [c_[prev] + alpha * (c_[nxt] - c_[prev]) for c_ in (u, v)]
    return person + 1, k, cols[0], cols[1]
