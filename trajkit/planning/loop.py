"""The receding-horizon planner of `trajkit plan-loop` (issue 13): its settings (`LoopSettings`), the candidates of
one re-plan (the lattice's arcs, none faster than the cruise speed, and with `via_headings` routes via waypoints,
`via_paths`) and the choice of the cheapest (`replan`: `scoring.score_paths`, `lookahead_s` ahead, every agent
held at its last predicted position after the model's horizon). The world it drives (the herd simulator) is
app's (`trajkit.app.closed_loop`): planning sees models and tables only.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.models.base import TrajectoryModel
from trajkit.planning.lattice import SPEED_RANGE, arcs, lattice
from trajkit.planning.scoring import CostWeights, score_paths
from trajkit.table.batch import Batch
from trajkit.table.schema import GRID_HZ

CRUISE_MPS = 1.0
"""The robot's cruise speed (m/s): driving straight, along a via route, and the lattice's fastest arc."""

GOAL_RADIUS_M = 1.5
"""The goal is reached within this distance."""

VIA_SPAN_DEG = 150.0
"""The waypoints of `via_paths` span headings within +-75 degrees of the line to the goal."""


@dataclass
class LoopSettings:
    """One closed-loop experiment: herd size, approach distance, time limit, re-planning period, lattice."""

    cows: int = 40
    approach_m: float = 18.0
    max_s: float = 60.0
    replan_s: float = 1.0
    safety_weight: float = 1.0
    crowding_weight: float = 0.0
    lookahead_s: float = 5.0  # the arcs are scored this far ahead (agents held after the model's horizon)
    turn_rates: int = 9  # odd: the straight arc is in the lattice
    speeds: int = 7
    max_turn_deg_s: float = 60.0
    via_headings: int = 0  # > 0: also routes via waypoints in this many headings (`via_paths`), a way around a herd
    via_m: float = 10.0  # the waypoints' distance from the robot

    def check(self) -> None:
        """Refuse settings that cannot run (a TrajkitError naming the option)."""
        check_range("loop_cows", self.cows)
        check_range("max_s", self.max_s)
        check_range("replan_s", self.replan_s)
        if self.replan_s < 1.0 / GRID_HZ:  # (the grid rate is the table's: a finer rule than the option's range)
            raise TrajkitError(f"--replan-s must be at least one grid step ({1 / GRID_HZ:.3f} s), got {self.replan_s}")
        for name in ("lookahead_s", "via_headings", "via_m", "safety_weight", "crowding_weight"):
            check_range(name, getattr(self, name))
        if not (math.isfinite(self.approach_m) and self.approach_m > 0):
            raise TrajkitError(f"approach_m must be > 0, got {self.approach_m}")

    def weights(self, zone_m: float) -> CostWeights:
        """The planner's cost weights, the safety radius set to the herd's flight zone `zone_m`."""
        return CostWeights(safety=self.safety_weight, crowding=self.crowding_weight, safety_m=zone_m)

    def lattice(self) -> np.ndarray:
        """The (turn rate, speed) of the lattice's arcs, the fastest at the cruise speed."""
        return lattice(self.turn_rates, self.speeds, self.max_turn_deg_s, CRUISE_MPS / SPEED_RANGE[1])


def via_paths(p: np.ndarray, goal: np.ndarray, headings: int, dist_m: float, steps: int) -> np.ndarray:
    """Routes [headings, steps, 2] at the cruise speed from `p` to a waypoint `dist_m` away, then on to `goal`
    (stopping there): the waypoints' bearings evenly spaced over VIA_SPAN_DEG about the bearing of the goal, so a
    route can go round what lies on the straight line, which no single arc of the lattice does."""
    d = goal - p
    base = math.atan2(d[1], d[0])
    span = math.radians(VIA_SPAN_DEG)
    bearings = [base] if headings == 1 else list(base + np.linspace(-span / 2, span / 2, headings))
    out = np.empty((len(bearings), steps, 2))
    s = np.arange(1, steps + 1) * CRUISE_MPS / GRID_HZ  # arc length along the route
    for i, b in enumerate(bearings):
        w = p + dist_m * np.array([math.cos(b), math.sin(b)])
        pts = np.stack([p, w, goal])
        seg = np.hypot(*np.diff(pts, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        out[i, :, 0] = np.interp(s, cum, pts[:, 0])
        out[i, :, 1] = np.interp(s, cum, pts[:, 1])
    return out


def straight_path(p: np.ndarray, goal: np.ndarray, steps: int) -> np.ndarray:
    """`steps` grid points at the cruise speed toward the goal, stopping on it."""
    d = goal - p
    dist = float(np.hypot(*d))
    u = d / max(dist, 1e-9)
    s = np.minimum(np.arange(1, steps + 1) * CRUISE_MPS / GRID_HZ, dist)
    return p[None] + s[:, None] * u[None]


def replan(model: TrajectoryModel, batch: Batch, pos: np.ndarray, heading: float, goal: np.ndarray,
           params: np.ndarray, weights: CostWeights, s: LoopSettings, per_plan: int) -> tuple[np.ndarray, float]:
    """The next `per_plan` grid points of the cheapest candidate from `pos` at `heading` (rad) toward `goal`, the
    one-window `batch` holding what the robot observed, and the scoring's time (ms). Each arc of `params` is made
    at least `per_plan` long (continued by its own turn rate and speed, so the chosen one is driven as made) and
    scored over max(the model's horizon, `lookahead_s`)."""
    steps = max(batch.pred_len, int(round(s.lookahead_s * GRID_HZ)))
    made = max(steps, per_plan)
    cand = arcs(pos, heading, params, made, 1.0 / GRID_HZ)
    if s.via_headings:
        cand = np.concatenate([cand, via_paths(pos, goal, s.via_headings, s.via_m, made)])
    t0 = time.perf_counter()
    table, _ = score_paths(model, batch, cand[:, :steps], goal, weights)
    ms = 1000 * (time.perf_counter() - t0)
    return cand[int(table["path"].iloc[0]), :per_plan], ms
