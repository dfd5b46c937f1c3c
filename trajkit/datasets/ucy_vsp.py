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

Static obstacles (some files, the UNIV scenes among them) may follow the splines, in the same pixel frame: a line
`N - number of line obstacles`, N lines `x1 y1 x2 y2 type - left(x,y) right(x,y), type` (a wall from its left to its
right end), a line `M - number of cylinder obstacles`, then three lines per cylinder: `x y - (center)`,
`radius type id - (radius, type, id)` and `start end - (start and end time)` (kept as written). `type` and `id` are
integers; a radius is >= 0. The section is optional; where it starts, it is whole: both counts and every line they
declare (a section cut short names its count line; a malformed line names itself). `static_map` maps it to metres.

Clean files take one pandas C parse (the comments cut off as `#` comments; an obstacle section, found by its first
comment, is parsed on its own); only a refused file is scanned line by line, to name the line at fault: a wrong
count of control points, splines or obstacles, a field count other than the line's, a non-numeric, non-finite or
non-integer value, a frame not after the previous control point's."""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from trajkit.core.errors import BadLineError, TrajkitError

if TYPE_CHECKING:
    from trajkit.datasets.geometry import PixelToWorld

FIELDS = ("x", "y", "frame", "gaze")
SEGMENT = ("x1", "y1", "x2", "y2", "type")
CYLINDER = (("x", "y"), ("radius", "type", "id"), ("start", "end"))
"""The fields of a line obstacle and of a cylinder's three lines."""
_CYLINDER_LINE = ("(center)", "(radius, type, id)", "(start and end time)")
_OBSTACLES_AT = re.compile(rb"(?m)^[^\r\n]*number of line obstacles")


@dataclass
class Obstacles:
    """The static obstacles after a vsp file's splines, in its pixel frame, in file order."""

    segments: np.ndarray  # [n, 4] x1 y1 x2 y2: a wall from its left to its right end
    segment_type: np.ndarray  # [n] int64
    centre: np.ndarray  # [m, 2] cylinders' centres
    radius: np.ndarray  # [m]
    cylinder_type: np.ndarray  # [m] int64
    cylinder_id: np.ndarray  # [m] int64
    time: np.ndarray  # [m, 2] start and end time, as written
    first_line: int  # the line of the number of line obstacles
    last_line: int


@dataclass
class Splines:
    """The control points of one vsp file, in file order: spline index (from 0), pixels, video frame; and the
    static obstacles after them (None where the file has no obstacle section)."""

    spline: np.ndarray  # int64
    u: np.ndarray
    v: np.ndarray
    frame: np.ndarray  # int64
    n_splines: int
    lines: int  # non-blank lines
    obstacles: Obstacles | None = None

    def __len__(self) -> int:
        return len(self.frame)


def _rows(text: str, first: int = 1) -> list[tuple[int, list[str]]]:
    """The non-blank lines of `text` as (line number from `first`, fields before any ` - ` comment)."""
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=first):
        tok = line.split(" - ", 1)[0].split()
        if tok:
            rows.append((lineno, tok))
    return rows


def _fast(raw: bytes, path: str) -> Splines | None:
    """One typed pandas parse of a clean file's splines (its obstacle section, found by its first comment, parsed
    on its own); None where anything is off in the splines (the line scan then names it)."""
    at = _OBSTACLES_AT.search(raw)
    if at is not None and at.start() > 0:
        head = raw[: at.start()]
        sp = _fast_splines(head)
        if sp is None:
            return None
        rows = _rows(raw[at.start():].decode("utf-8", errors="replace"),
                     len(head.decode("utf-8", errors="replace").splitlines()) + 1)
        try:
            sp.obstacles = _obstacles(path, rows, 0)
        except BadLineError:
            return None  # the line scan names it (its message is the authority)
        sp.lines += len(rows)
        return sp
    return _fast_splines(raw)


def _fast_splines(raw: bytes) -> Splines | None:
    """The pandas parse of splines only."""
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


def _integers(path: str, lineno: int, tok: list[str], names: tuple[str, ...], vals: list[float],
              which: tuple[str, ...]) -> None:
    """Refuse a field of `which` (of the line's `names`) that is not an integer."""
    for name in which:
        f = vals[names.index(name)]
        if f != int(f):
            raise BadLineError(path, lineno, f"{name} {tok[names.index(name)]!r} is not an integer")


def _obstacles(path: str, rows: list[tuple[int, list[str]]], pos: int) -> Obstacles:
    """The obstacle section from `rows[pos]` (its number of line obstacles) to the end of the file; it must hold
    exactly what its two counts declare."""
    n_at = rows[pos][0]
    n = _count(path, n_at, rows[pos][1], "the number of line obstacles", 0)
    pos += 1
    seg: list[list[float]] = []
    for i in range(n):
        if pos >= len(rows) or len(rows[pos][1]) == 1:
            nxt = f"line {rows[pos][0]} is a count" if pos < len(rows) else "the file ends"
            raise BadLineError(path, n_at, f"declares {n} line obstacles, but only {i} follow ({nxt})")
        at, tok = rows[pos]
        vals = numeric_fields(path, at, tok, SEGMENT)
        _integers(path, at, tok, SEGMENT, vals, ("type",))
        seg.append(vals)
        pos += 1
    if pos >= len(rows):
        raise BadLineError(path, n_at, f"the file ends after the {n} line obstacles this line declares: the "
                                       "number of cylinder obstacles is due next")
    m_at = rows[pos][0]
    if len(rows[pos][1]) != 1 and n:
        raise BadLineError(path, n_at, f"declares {n} line obstacles, but more follow (line {m_at})")
    m = _count(path, m_at, rows[pos][1], "the number of cylinder obstacles", 0)
    pos += 1
    cyl: list[list[float]] = []
    for c in range(1, m + 1):
        vals = []
        for names, label in zip(CYLINDER, _CYLINDER_LINE, strict=True):
            if pos >= len(rows):
                raise BadLineError(path, m_at, f"declares {m} cylinder obstacles, but the file ends in cylinder "
                                               f"{c}, where its {label} line is due")
            at, tok = rows[pos]
            if len(tok) != len(names):
                raise BadLineError(path, at, f"expected the {label} line of cylinder {c} of {m} (line {m_at}): "
                                             f"{len(names)} fields ({' '.join(names)}), got {len(tok)}")
            got = numeric_fields(path, at, tok, names)
            if names is CYLINDER[1]:
                _integers(path, at, tok, names, got, ("type", "id"))
                if got[0] < 0:
                    raise BadLineError(path, at, f"negative radius {tok[0]!r}")
            vals += got
            pos += 1
        cyl.append(vals)
    if pos < len(rows):
        raise BadLineError(path, rows[pos][0], f"more lines after the {m} cylinder obstacles that line {m_at} "
                                               "declares")
    s = np.asarray(seg, np.float64).reshape(-1, 5)
    c_ = np.asarray(cyl, np.float64).reshape(-1, 7)
    return Obstacles(segments=s[:, :4].copy(), segment_type=s[:, 4].astype(np.int64), centre=c_[:, :2].copy(),
                     radius=c_[:, 2].copy(), cylinder_type=c_[:, 3].astype(np.int64),
                     cylinder_id=c_[:, 4].astype(np.int64), time=c_[:, 5:].copy(), first_line=n_at,
                     last_line=rows[pos - 1][0])


def _slow(raw: bytes, path: str) -> Splines:
    """Line-by-line parse naming the first line at fault (the authority: the fast path only ever defers to it)."""
    rows = _rows(raw.decode("utf-8", errors="replace"))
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
    obstacles = None
    if pos < len(rows):
        at, tok = rows[pos]
        if len(tok) == len(FIELDS) and n:
            raise BadLineError(path, count_at, f"spline {n} declares {k} control points, but more follow "
                                               f"(line {at})")
        if len(tok) == 1 and pos + 1 < len(rows) and len(rows[pos + 1][1]) == len(FIELDS):
            raise BadLineError(path, at, f"more splines than the {n} the first line (line {rows[0][0]}) declares")
        if len(tok) != 1:
            raise BadLineError(path, at, f"after the {n} splines that line {rows[0][0]} declares, expected the "
                                         f"number of line obstacles (one number), got {len(tok)} fields")
        obstacles = _obstacles(path, rows, pos)  # a count not followed by a control point
    return Splines(spline=np.asarray(spline, np.int64), u=np.asarray(u, np.float64), v=np.asarray(v, np.float64),
                   frame=np.asarray(frame, np.int64), n_splines=n, lines=len(rows), obstacles=obstacles)


def static_map(obs: Obstacles, transform: PixelToWorld) -> dict[str, Any]:
    """The obstacles in world metres, as the table metadata's `static_map` entry of their scene (docs/format.md):
    end points and centres through `transform`; a radius times the map's metres per pixel at its centre (the
    equal-area disc, where the x and y scales differ); types, ids and times as written."""
    x, y = transform.apply(obs.segments[:, [0, 2]].ravel(), obs.segments[:, [1, 3]].ravel())
    ends = np.c_[x.reshape(-1, 2), y.reshape(-1, 2)][:, [0, 2, 1, 3]]  # x1 y1 x2 y2
    cx, cy = transform.apply(obs.centre[:, 0], obs.centre[:, 1])
    r = obs.radius * transform.scale_at(obs.centre[:, 0], obs.centre[:, 1])
    segments = [{"x1": float(a), "y1": float(b), "x2": float(c), "y2": float(d), "type": int(k)}
                for (a, b, c, d), k in zip(ends, obs.segment_type, strict=True)]
    cylinders = [{"x": float(a), "y": float(b), "radius": float(rr), "type": int(k), "id": int(i),
                  "start": float(t0), "end": float(t1)}
                 for a, b, rr, k, i, (t0, t1) in zip(cx, cy, r, obs.cylinder_type, obs.cylinder_id, obs.time,
                                                     strict=True)]
    return {"lines": segments, "cylinders": cylinders, "file_lines": [obs.first_line, obs.last_line]}


def parse_vsp(raw: bytes, path: str) -> Splines:
    """The control points of a vsp file's bytes; any malformed line is a BadLineError naming `path` and the line."""
    fast = _fast(raw, path) if raw.strip() else None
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
