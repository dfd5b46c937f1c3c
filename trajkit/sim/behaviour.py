"""How an animal responds to the robot: swappable response models, registered by name in `RESPONSES`.

A response model returns the velocity (m/s) the robot adds to each animal's own motion; the herd multiplies it by
`HerdConfig.response_strength` (0: the herd ignores the robot) before adding it (trajkit.sim.animals).

Two forms are accepted:

- a plain function `(cow_xy [N,2], robot_xy [2], robot_vel [2], flight_zone_m) -> [N,2]` (`ResponseModel`), such
  as `flight_zone_response` and `no_response`;
- a `HerdResponse` object, whose `respond(herd, robot_xy, robot_vel, flight_zone_m)` also sees each animal's
  heading, shoulder and own flight-zone scale (the point of balance needs them). It is callable with the plain
  signature too (each animal then faces away from the robot).

The default is `point_of_balance` (`PointOfBalanceResponse`), the flight zone and point of balance as livestock
handlers describe them (Grandin's low-stress handling): an animal moves away when the handler enters its flight
zone and stops when the handler leaves it; a handler behind the point of balance at the shoulder drives it
forward, one ahead of it makes it back up and turn away.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

ResponseModel = Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]
"""(cow_xy [N,2], robot_xy [2], robot_vel [2], flight_zone_m) -> added cow velocity [N,2] in m/s."""


def _urgency(away: np.ndarray, robot_vel: np.ndarray) -> np.ndarray:
    """0.4 + how much the robot drives at each animal: cos(angle between the robot's velocity and the robot->animal
    ray), clipped to [0, 1], times the robot's speed in m/s (capped at 1.5)."""
    speed = float(np.linalg.norm(robot_vel))
    return 0.4 + np.clip(away @ robot_vel / max(speed, 1e-6), 0.0, 1.0) * min(speed, 1.5)


def flight_zone_response(cow_xy: np.ndarray, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
    """Inside the flight zone a cow moves straight away from the robot, faster the closer it is and the more
    the robot heads at it: speed = 1.6 m/s * (1 - d / zone) * (0.4 + heading), heading = cos(angle between the
    robot's velocity and the robot->cow ray), clipped to [0, 1], times the robot's speed in m/s (capped at 1.5)."""
    rel = cow_xy - robot_xy
    d = np.linalg.norm(rel, axis=1)
    u = rel / np.maximum(d, 1e-6)[:, None]
    closeness = np.clip(1.0 - d / zone_m, 0.0, 1.0)
    return u * (1.6 * closeness * _urgency(u, robot_vel))[:, None]


def linear_push(xy: np.ndarray, robot_xy: np.ndarray, radius_m: float, gain: float) -> np.ndarray:
    """The planted response (trajkit.sim.planted): every agent within `radius_m` of the robot is pushed straight away
    from it at gain * (radius_m - d) m/s (d its distance; `gain` in 1/s), and not at all beyond, a closed form a
    model can learn from the relative position alone. An agent exactly on the robot is pushed along +x."""
    rel = np.asarray(xy, np.float64) - np.asarray(robot_xy, np.float64)
    d = np.linalg.norm(rel, axis=1)
    away = np.where(d[:, None] > 1e-9, rel / np.maximum(d, 1e-9)[:, None], np.array([1.0, 0.0]))
    return away * (gain * np.clip(radius_m - d, 0.0, None))[:, None]


def no_response(cow_xy: np.ndarray, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
    """Cows ignore the robot (a baseline to compare responses against)."""
    return np.zeros_like(cow_xy)


class HerdResponse:
    """A response model that sees the herd's state (headings, shoulders, flight-zone scales), not only positions."""

    def respond(self, herd: Any, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
        """Added velocity [N,2] (m/s) of every animal of `herd` (with `.xy`, `.yaw`, `.shoulder()`,
        `.zone_scale`) to the robot at `robot_xy` moving at `robot_vel`."""
        raise NotImplementedError

    def __call__(self, cow_xy: np.ndarray, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
        """The plain `ResponseModel` form: every animal faces away from the robot, shoulder at its centre."""
        rel = cow_xy - robot_xy
        yaw = np.arctan2(rel[:, 1], rel[:, 0])
        view = _View(cow_xy, yaw, cow_xy, np.ones(len(cow_xy)))
        return self.respond(view, robot_xy, robot_vel, zone_m)


class _View:
    """The part of a herd a HerdResponse reads, for callers that only have positions."""

    def __init__(self, xy: np.ndarray, yaw: np.ndarray, shoulder: np.ndarray, zone_scale: np.ndarray) -> None:
        self.xy, self.yaw, self._shoulder, self.zone_scale = xy, yaw, shoulder, zone_scale

    def shoulder(self) -> np.ndarray:
        return self._shoulder


class PointOfBalanceResponse(HerdResponse):
    """Flight zone and point of balance. For animal k at x_k heading h_k = (cos psi_k, sin psi_k), shoulder s_k
    (half-way from the barrel's centre to its front), flight-zone radius Z_k = zone_m * zone_scale_k, and the robot
    at r moving at u:

        d = |x_k - r|,  a = (x_k - r) / d                     distance and the away-from-the-robot direction
        p = clip(1 - d / Z_k, 0, 1)                           pressure: 0 outside the flight zone
        lam = (r - s_k) . h_k                                 > 0: the robot is ahead of the point of balance
        b = -tanh(lam / w)                                    +1 behind it (go forward), -1 ahead (back up)
        g = 0.4 + clip(a . u / |u|, 0, 1) * min(|u|, 1.5)     urgency: the robot driving at the animal
        v_k = v0 * p * g * normalise(b h_k + c a)

    with v0 = `speed` (1.6 m/s), w = `balance_width_m` (0.5 m) and c = `away_weight` (0.5). So the animal moves
    away as soon as the robot enters its flight zone and stops when it leaves (p = 0); with the robot behind the
    shoulder it walks on forward (and a little away), with the robot ahead of the shoulder it backs up, which
    turns it away (its heading follows its velocity); beside the shoulder it steps sideways. The herd scales
    v_k by `HerdConfig.response_strength`."""

    def __init__(self, speed: float = 1.6, balance_width_m: float = 0.5, away_weight: float = 0.5) -> None:
        self.speed, self.balance_width_m, self.away_weight = speed, balance_width_m, away_weight

    def respond(self, herd: Any, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
        """The added velocity [N,2] of the class docstring."""
        rel = herd.xy - robot_xy
        d = np.linalg.norm(rel, axis=1)
        away = rel / np.maximum(d, 1e-6)[:, None]
        p = np.clip(1.0 - d / (zone_m * herd.zone_scale), 0.0, 1.0)
        h = np.column_stack([np.cos(herd.yaw), np.sin(herd.yaw)])
        lam = ((robot_xy - herd.shoulder()) * h).sum(1)
        b = -np.tanh(lam / self.balance_width_m)
        direction = b[:, None] * h + self.away_weight * away
        direction /= np.maximum(np.linalg.norm(direction, axis=1), 1e-9)[:, None]
        return direction * (self.speed * p * _urgency(away, robot_vel))[:, None]


RESPONSES: dict[str, ResponseModel] = {
    "point_of_balance": PointOfBalanceResponse(),
    "flight_zone": flight_zone_response,
    "none": no_response,
}
"""Response models by name (`HerdConfig.response`, `trajkit simulate herd --response`)."""


def added_velocity(response: ResponseModel, herd: Any, robot: Any, zone_m: float, strength: float) -> np.ndarray:
    """`strength` times the velocity `response` adds to every animal of `herd` for `robot` (`.xy`, `.vel`);
    exactly zero for strength 0 (the model is not even called)."""
    if strength == 0.0:
        return np.zeros_like(herd.xy)
    if isinstance(response, HerdResponse):
        v = response.respond(herd, robot.xy, robot.vel, zone_m)
    else:
        v = response(herd.xy, robot.xy, robot.vel, zone_m)
    return strength * np.asarray(v, np.float64)

