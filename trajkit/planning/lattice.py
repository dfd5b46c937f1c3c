"""The planner's lattice: constant turn rate x speed arcs (`lattice`, `arcs`) from the robot's last observed
position and heading (`lattice_paths`), the candidates `trajkit plan` ranks and `plan-loop` re-plans with."""

from __future__ import annotations

import math

import numpy as np

from trajkit.core.ranges import check_range
from trajkit.models.arcs import ctrv_arc

MIN_SPEED = 0.5
"""m/s: the lattice's reference speed is the robot's observed speed, but at least this (a stopped robot still gets
paths that move)."""

SPEED_RANGE = (0.25, 1.5)
"""Smallest and largest speed factor of the lattice (times the reference speed)."""


def lattice(turn_rates: int = 8, speeds: int = 8, max_turn_deg_s: float = 60.0, ref_speed: float = 1.0,
            max_speed: float | None = None) -> np.ndarray:
    """The (turn rate rad/s, speed m/s) of each lattice path, [turn_rates * speeds, 2], turn rate major: turn rates
    evenly spaced in [-max, +max] (one count: 0), speeds evenly spaced from `ref_speed` times SPEED_RANGE's first
    factor to its last, the top capped at `max_speed` (the robot's own top speed; one count: `ref_speed`, capped)."""
    check_range("turn_rates", turn_rates)
    check_range("speeds", speeds)
    check_range("max_turn_deg", max_turn_deg_s)
    if max_speed is not None:
        check_range("max_speed", max_speed)
    w = math.radians(max_turn_deg_s)
    omegas = np.linspace(-w, w, turn_rates) if turn_rates > 1 else np.zeros(1)
    top = ref_speed * SPEED_RANGE[1] if max_speed is None else min(ref_speed * SPEED_RANGE[1], max_speed)
    low = min(ref_speed * SPEED_RANGE[0], top)
    v = np.linspace(low, top, speeds) if speeds > 1 else np.full(1, min(ref_speed, top))
    om, vv = np.meshgrid(omegas, v, indexing="ij")
    return np.stack([om.reshape(-1), vv.reshape(-1)], axis=1)


def arcs(p0: np.ndarray, heading: float, params: np.ndarray, pred_len: int, dt: float) -> np.ndarray:
    """Constant turn rate and speed arcs [P, pred_len, 2] from `p0` at `heading` (rad, counter-clockwise from +x),
    one per row (omega rad/s, v m/s) of `params`, in closed form (`models.arcs.ctrv_arc`: exact whatever the step;
    straight where omega is 0), positions at t = dt, 2 dt, ..., pred_len dt."""
    t = np.arange(1, pred_len + 1, dtype=np.float64) * dt
    params = np.asarray(params, np.float64)
    p = np.broadcast_to(np.asarray(p0, np.float64), (len(params), 2))
    return ctrv_arc(p, np.full(len(params), float(heading)), params[:, 0], params[:, 1], t)


def lattice_paths(last_pos: np.ndarray, last_vel: np.ndarray | None, pred_len: int, dt: float,
                  turn_rates: int = 8, speeds: int = 8, max_turn_deg_s: float = 60.0,
                  heading: float | None = None, max_speed: float | None = None) -> np.ndarray:
    """The planning lattice [turn_rates * speeds, pred_len, 2] (metres): constant-curvature arcs (`lattice`, `arcs`)
    from the robot's last observed position, starting along its last observed velocity; the reference speed is
    its speed, at least MIN_SPEED. Where the velocity is unknown or under 5 cm/s the heading is `heading` (rad; the
    planner passes the direction of the goal), else +x. No path is faster than `max_speed` (m/s) where given."""
    speed = float(np.hypot(*last_vel)) if last_vel is not None else 0.0
    params = lattice(turn_rates, speeds, max_turn_deg_s, max(speed, MIN_SPEED), max_speed)
    return arcs(np.asarray(last_pos, np.float64), start_heading(last_vel, heading), params, pred_len, dt)


def start_heading(last_vel: np.ndarray | None, fallback: float | None = None) -> float:
    """Where the lattice's arcs start: along the last observed velocity, or (unknown or under 5 cm/s) `fallback`
    (rad), else +x."""
    speed = float(np.hypot(*last_vel)) if last_vel is not None else 0.0
    if speed >= 0.05:
        return math.atan2(float(last_vel[1]), float(last_vel[0]))
    return 0.0 if fallback is None else fallback
