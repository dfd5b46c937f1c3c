"""Robot routes that cannot be predicted from their past (issue 22, items 4 and 5): a seeded robot that drives on
and, at random times, stops, turns or changes speed.

`ManoeuvreRobot` has the herd world's robot interface (`xy`, `vel`, `yaw`, `step(dt)`), so it replaces the waypoint
robot of `trajkit.sim.world.make_world` (`trajkit simulate herd-truth --routes manoeuvres`) and drives the planted
scenario (trajkit.sim.planted). Manoeuvres come at exponential gaps (mean `mean_gap_s`): a stop (the robot slows to
rest, waits `stop_s`, then drives on at a new speed), a turn (a new heading up to `turn_deg` either way, turned at
`turn_rate` rad/s) or a speed change (a new speed drawn in `speed_mps`); speeds change at `accel` m/s^2. Beyond
`area_m` from `centre` the robot heads back towards the centre (within 45 degrees of it), so it keeps
meeting the herd. With `jitter` > 0 a Brownian displacement (`jitter` m per square-root second, about 5 cm a 15 Hz
step at 0.2) is added to the drive, as a teleoperated robot's unsteady motion: even between manoeuvres its next
position is then not the extrapolation of its past. Every draw comes from the robot's own stream, at times set by
that stream alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trajkit.core.errors import TrajkitError

ROUTE_KINDS = ("waypoints", "manoeuvres")
"""Robot routes of the truth tables: the waypoint loop (the default) or random manoeuvres."""


@dataclass(frozen=True)
class ManoeuvreSettings:
    """The random manoeuvres of a `ManoeuvreRobot` (module docstring); p_stop + p_turn + p_speed = 1."""

    area_m: float = 20.0
    centre: tuple[float, float] = (0.0, 0.0)
    speed_mps: tuple[float, float] = (0.3, 1.5)
    mean_gap_s: float = 2.0
    stop_s: tuple[float, float] = (0.5, 2.5)
    turn_deg: float = 120.0
    turn_rate: float = 1.2
    accel: float = 2.0
    p_stop: float = 0.25
    p_turn: float = 0.45
    p_speed: float = 0.30
    jitter: float = 0.0

    def check(self) -> None:
        """Refuse settings a route cannot honour."""
        lo, hi = self.speed_mps
        if not 0.0 < lo <= hi:
            raise TrajkitError(f"route speeds must satisfy 0 < min <= max, got {self.speed_mps}")
        if min(self.area_m, self.mean_gap_s, self.turn_rate, self.accel) <= 0 or self.jitter < 0:
            raise TrajkitError("route area_m, mean_gap_s, turn_rate and accel must be > 0, jitter >= 0")
        if min(self.p_stop, self.p_turn, self.p_speed) < 0 or abs(self.p_stop + self.p_turn + self.p_speed - 1) > 1e-9:
            raise TrajkitError("route p_stop, p_turn and p_speed must be >= 0 and sum to 1")


class ManoeuvreRobot:
    """A robot driving random manoeuvres (module docstring): position `xy`, velocity `vel`, heading `yaw`."""

    def __init__(self, rng: np.random.Generator, settings: ManoeuvreSettings, xy: np.ndarray | None = None,
                 yaw: float | None = None) -> None:
        settings.check()
        self.s = settings
        self.rng = rng
        c = np.asarray(settings.centre, np.float64)
        if xy is None:  # on the area's edge, heading into it
            a = rng.uniform(-math.pi, math.pi)
            xy = c + settings.area_m * np.array([math.cos(a), math.sin(a)])
        self.xy = np.asarray(xy, np.float64).copy()
        if yaw is None:
            d = c - self.xy
            yaw = math.atan2(d[1], d[0]) + rng.uniform(-0.5, 0.5)
        self.yaw = float(yaw)
        self.target_yaw = self.yaw
        self.speed = self.target_speed = float(rng.uniform(*settings.speed_mps))
        self.vel = self.speed * np.array([math.cos(self.yaw), math.sin(self.yaw)])
        self.t = 0.0
        self.next_event = float(rng.exponential(settings.mean_gap_s))
        self.resume_at: float | None = None
        self.back_offset: float | None = None

    def _manoeuvre(self) -> None:
        s, rng = self.s, self.rng
        kind, a, b = rng.uniform(), rng.uniform(-1.0, 1.0), rng.uniform()
        if kind < s.p_stop:
            self.target_speed = 0.0
            self.resume_at = self.t + s.stop_s[0] + b * (s.stop_s[1] - s.stop_s[0])
        elif kind < s.p_stop + s.p_turn:
            self.target_yaw = self.yaw + math.radians(s.turn_deg) * a
        else:
            self.target_speed = s.speed_mps[0] + b * (s.speed_mps[1] - s.speed_mps[0])
            self.resume_at = None
        self.next_event = self.t + float(rng.exponential(s.mean_gap_s))

    def step(self, dt: float) -> None:
        """Advance by dt seconds: manoeuvres due, the way back into the area, then turn, speed and move."""
        s = self.s
        self.t += dt
        if self.t >= self.next_event:
            self._manoeuvre()
        if self.resume_at is not None and self.t >= self.resume_at:
            self.resume_at = None
            self.target_speed = float(self.rng.uniform(*s.speed_mps))
        out = self.xy - np.asarray(s.centre, np.float64)
        if np.hypot(*out) > s.area_m:  # outside: head back in, within 45 degrees of the centre (drawn on leaving)
            if self.back_offset is None:
                self.back_offset = float(self.rng.uniform(-0.25, 0.25) * math.pi)
            self.target_yaw = math.atan2(-out[1], -out[0]) + self.back_offset
        else:
            self.back_offset = None
        err = (self.target_yaw - self.yaw + math.pi) % (2 * math.pi) - math.pi
        turn = float(np.clip(err, -s.turn_rate * dt, s.turn_rate * dt))
        self.yaw += turn
        self.target_yaw = self.yaw + err - turn
        self.speed += float(np.clip(self.target_speed - self.speed, -s.accel * dt, s.accel * dt))
        self.vel = self.speed * np.array([math.cos(self.yaw), math.sin(self.yaw)])
        self.xy = self.xy + self.vel * dt
        if s.jitter > 0:  # the unsteady part of the drive (module docstring)
            self.xy = self.xy + s.jitter * math.sqrt(dt) * self.rng.standard_normal(2)


def check_routes(routes: str) -> str:
    """`routes` if it is one of ROUTE_KINDS, else a TrajkitError naming them."""
    if routes not in ROUTE_KINDS:
        raise TrajkitError(f"unknown --routes {routes!r}; known: {', '.join(ROUTE_KINDS)}")
    return routes
