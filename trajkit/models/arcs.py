"""The one constant turn rate and velocity (CTRV) arc, in closed form: what CTRV the model extrapolates, what the
planner's lattice drives and what `trajkit respond`'s left and right turns are (`trajkit.planning`).

In models/ (not planning/) so that the model, below the planner in the layers, uses the same arc.
"""

from __future__ import annotations

import numpy as np


def ctrv_arc(p0: np.ndarray, heading: np.ndarray | float, omega: np.ndarray | float, speed: np.ndarray | float,
             t: np.ndarray, straight_below: float = 1e-9) -> np.ndarray:
    """Positions [..., len(t), 2] along arcs from `p0` [..., 2] at `heading` (rad, counter-clockwise from +x) with
    turn rate `omega` (rad/s) and speed `speed` (m/s), each [...] or a scalar, at the times `t` [T] (s after p0):
    exact whatever the step; a straight line where |omega| < `straight_below`."""
    h = np.asarray(heading, np.float64)[..., None]
    om = np.asarray(omega, np.float64)[..., None]
    v = np.asarray(speed, np.float64)[..., None]
    t = np.asarray(t, np.float64)
    small = np.abs(om) < straight_below
    safe = np.where(small, 1.0, om)
    th = h + safe * t
    x = np.where(small, v * t * np.cos(h), v / safe * (np.sin(th) - np.sin(h)))
    y = np.where(small, v * t * np.sin(h), -v / safe * (np.cos(th) - np.cos(h)))
    return np.asarray(p0, np.float64)[..., None, :] + np.stack([x, y], axis=-1)
