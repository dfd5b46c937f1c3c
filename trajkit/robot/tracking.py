"""Multi-object tracking of cluster centres: a constant-velocity Kalman filter per track (state x, y, vx, vy in
the world frame), Hungarian assignment (scipy) on the Mahalanobis distance inside a distance gate, as a matching
cascade (tracks seen at the last scan first, coasting ones after, with a gate that widens while coasting), a
robust update, birth/confirmation/death rules and class voting over each track's life.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from trajkit.core.config import STRICT
from trajkit.core.errors import TrajkitError

UNKNOWN = "unknown"


@dataclass
class TrackerSettings:
    """Tracker parameters (the `[tracking]` table of pipelines/arath.toml)."""

    __pydantic_config__ = STRICT

    accel_std: float = 0.3
    meas_std_m: float = 0.25
    gate_m: float = 2.0
    confirm_hits: int = 3
    max_misses: int = 300
    init_speed_std: float = 1.0
    robust_k: float = 2.0
    coast_damping: float = 0.9
    coast_gate_growth_mps: float = 0.2
    max_gate_m: float = 2.5
    view_radius_m: float = 19.0
    max_unseen_s: float = 120.0

    def check(self) -> None:
        """Refuse impossible settings."""
        if self.gate_m <= 0 or self.meas_std_m <= 0 or self.confirm_hits < 1 or self.max_misses < 0:
            raise TrajkitError("tracking: gate_m, meas_std_m > 0, confirm_hits >= 1 and max_misses >= 0 required")


@dataclass
class Track:
    """One track: its id, filter state, counters, class votes and the filtered positions it was updated at."""

    tid: int
    x: np.ndarray
    p: np.ndarray
    hits: int = 1
    misses: int = 0
    last_ns: int = 0
    confirmed: bool = False
    votes: Counter = field(default_factory=Counter)
    history: list[tuple[int, float, float]] = field(default_factory=list)

    @property
    def label(self) -> str:
        """The class voted most often over the track's life (ties: alphabetical), or 'unknown'."""
        if not self.votes:
            return UNKNOWN
        best = max(self.votes.values())
        return sorted(c for c, v in self.votes.items() if v == best)[0]


class Tracker:
    """Track 2D centres over scans: `step(stamp_ns, centres, classes)`, then `tracks()` when done."""

    def __init__(self, s: TrackerSettings):
        s.check()
        self.s = s
        self.live: list[Track] = []
        self.done: list[Track] = []
        self.next_id = 0
        self.last_ns: int | None = None
        self.prev_dt: float | None = None

    def _predict(self, dt: float) -> None:
        f = np.eye(4)
        f[0, 2] = f[1, 3] = dt
        q1 = np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]) * self.s.accel_std**2
        q = np.zeros((4, 4))
        q[np.ix_([0, 2], [0, 2])] = q1
        q[np.ix_([1, 3], [1, 3])] = q1
        if not self.live:
            return
        x = np.array([t.x for t in self.live])
        coasting = np.array([t.last_ns < (self.last_ns or 0) for t in self.live])
        x[coasting, 2:] *= self.s.coast_damping  # coasting: a grazing animal rarely keeps its speed
        x = x @ f.T
        p = f @ np.array([t.p for t in self.live]) @ f.T + q
        for i, t in enumerate(self.live):
            t.x, t.p = x[i], p[i]

    def step(self, stamp_ns: int, z: np.ndarray, classes: list[str | None],
             weak: list[str | None] | None = None, weak_weight: float | np.ndarray = 0.0,
             sensor_xy: np.ndarray | None = None) -> None:
        """Predict all tracks to `stamp_ns`, assign the measured centres `z` (M, 2), update, birth and death.

        `classes` are the detections' classes per centre (vote 1 each); `weak` optional LiDAR-shape classes
        (vote `weak_weight` each, or one weight per centre), so camera evidence dominates whenever it exists.
        With `sensor_xy` and `view_radius_m` set, a track predicted outside the sensor's view is not missed, only
        unseen: it survives up to `max_unseen_s`, so an animal that walks out of range and back keeps its id."""
        weak = weak if weak is not None else [None] * len(z)
        ww = np.broadcast_to(np.asarray(weak_weight, np.float64), (len(z),))
        s = self.s
        prev_ns = self.last_ns
        if self.last_ns is not None:
            self.prev_dt = (stamp_ns - self.last_ns) / 1e9
            self._predict(self.prev_dt)
        self.last_ns = stamp_ns
        r = np.eye(2) * s.meas_std_m**2
        m = len(z)
        assigned = np.full(m, False)
        if self.live and m:
            pos = np.array([t.x[:2] for t in self.live])
            sinv = np.linalg.inv(np.array([t.p[:2, :2] for t in self.live]) + r)
            diff = z[None, :, :] - pos[:, None, :]
            maha = np.einsum("tmi,tij,tmj->tm", diff, sinv, diff)
            eucl = np.linalg.norm(diff, axis=2)
            dt_scan = 0.1 if self.prev_dt is None else self.prev_dt
            unseen = np.array([(stamp_ns - t.last_ns) / 1e9 - dt_scan for t in self.live])
            g = np.minimum(s.gate_m + s.coast_gate_growth_mps * np.maximum(unseen, 0.0), s.max_gate_m)
            gate = eucl <= g[:, None]
            recent = np.array([t.last_ns == prev_ns for t in self.live])
            # matching cascade: tracks updated at the last scan choose first, coasting ones take what is left,
            # so a coasting track's wide gate cannot steal a neighbour's measurement
            for stage in (recent, ~recent):
                ti_s = np.flatnonzero(stage)
                mi_s = np.flatnonzero(~assigned)
                if len(ti_s) == 0 or len(mi_s) == 0:
                    continue
                sub_gate = gate[np.ix_(ti_s, mi_s)]
                cost = np.where(sub_gate, maha[np.ix_(ti_s, mi_s)], 1e6)
                rows, cols = linear_sum_assignment(cost)
                for ri, ci in zip(rows, cols, strict=True):
                    if not sub_gate[ri, ci]:
                        continue
                    t, mi = self.live[ti_s[ri]], mi_s[ci]
                    # robust (Huber-like) update: an innovation beyond `robust_k` sigma inflates R, so a centre
                    # pulled off by partial occlusion or a merge moves the track less
                    m2 = float(maha[ti_s[ri], mi])
                    infl = max(1.0, m2 / s.robust_k**2) if s.robust_k > 0 else 1.0
                    sm = t.p[:2, :2] + r * infl
                    k = t.p[:, :2] @ np.linalg.inv(sm)
                    t.x = t.x + k @ (z[mi] - t.x[:2])
                    t.p = (np.eye(4) - k @ np.eye(2, 4)) @ t.p
                    t.hits += 1
                    t.misses = -1  # reset below
                    t.last_ns = stamp_ns
                    self._vote(t, classes[mi], weak[mi], float(ww[mi]))
                    t.history.append((stamp_ns, float(t.x[0]), float(t.x[1])))
                    assigned[mi] = True
        keep: list[Track] = []
        for t in self.live:
            in_view = (sensor_xy is None or s.view_radius_m <= 0
                       or float(np.hypot(*(t.x[:2] - sensor_xy))) <= s.view_radius_m)
            if t.misses < 0 or in_view:
                t.misses += 1
            if t.hits >= s.confirm_hits:
                t.confirmed = True
            unseen_s = (stamp_ns - t.last_ns) / 1e9
            dead = (t.misses > s.max_misses or unseen_s > s.max_unseen_s
                    or (not t.confirmed and (t.misses > 1 or unseen_s > 0.5)))
            if dead:
                if t.confirmed:
                    self.done.append(t)
            else:
                keep.append(t)
        self.live = keep
        for mi in np.flatnonzero(~assigned):
            p0 = np.diag([s.meas_std_m**2, s.meas_std_m**2, s.init_speed_std**2, s.init_speed_std**2])
            t = Track(self.next_id, np.array([z[mi, 0], z[mi, 1], 0.0, 0.0]), p0, last_ns=stamp_ns)
            self._vote(t, classes[mi], weak[mi], float(ww[mi]))
            t.history.append((stamp_ns, float(z[mi, 0]), float(z[mi, 1])))
            self.next_id += 1
            self.live.append(t)

    @staticmethod
    def _vote(t: Track, cls: str | None, weak: str | None, weak_weight: float) -> None:
        if cls is not None:
            t.votes[cls] += 1.0
        if weak is not None and weak_weight > 0:
            t.votes[weak] += weak_weight

    def tracks(self) -> list[Track]:
        """All confirmed tracks (finished and still live), ordered by id."""
        out = self.done + [t for t in self.live if t.confirmed or t.hits >= self.s.confirm_hits]
        return sorted(out, key=lambda t: t.tid)
