"""The herd simulator's settings (`HerdConfig`): one seeded, checked dataclass for the world, the herd's bodies,
motion and response, and the sensors."""

from __future__ import annotations

from dataclasses import dataclass

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.sim.behaviour import RESPONSES


@dataclass
class HerdConfig:
    """Everything the simulator needs; seeded and deterministic.

    Herd (trajkit.sim.bodies, trajkit.sim.animals): `calf_fraction` and `large_fraction` of the animals are calves
    and large cows (the rest adult cows), each class with its own body distribution; `leader_fraction` of the
    adults lead a group the others follow (calves follow their mother); grazing bouts last `graze_bout_s` and
    walking bouts `walk_bout_s` on average (exponential), walking at `walk_speed_mps`.
    Response (trajkit.sim.behaviour): the model `response` (by name), the flight-zone radius `flight_zone_m`
    (each animal's own is 0.8-1.2x it, calves 1.3x, large cows 0.8x) and `response_strength`, which scales the
    velocity the robot adds (0: the herd ignores the robot; 1: the documented model; 2: twice as flighty)."""

    n_cows: int = 40
    duration_s: float = 120.0
    seed: int = 0
    beams: int = 16
    azimuths: int = 1800
    lidar_hz: float = 10.0
    camera_hz: float = 10.0
    odom_hz: float = 50.0
    lidar_max_range_m: float = 60.0
    range_noise_m: float = 0.02
    dropout: float = 0.02
    herd_radius_m: float = 20.0
    paddock_half_m: float = 60.0
    n_trees: int = 4
    n_troughs: int = 2
    slope: tuple[float, float] = (0.04, -0.02)
    n_bumps: int = 12
    bump_height_m: float = 0.35
    robot_speed_mps: tuple[float, float] = (0.5, 1.5)
    waypoints: list[tuple[float, float]] | None = None
    response: str = "point_of_balance"
    flight_zone_m: float = 6.5
    response_strength: float = 1.0
    calf_fraction: float = 0.2
    large_fraction: float = 0.15
    leader_fraction: float = 0.15
    group_radius_m: float = 10.0
    graze_bout_s: float = 45.0
    walk_bout_s: float = 10.0
    walk_speed_mps: tuple[float, float] = (0.3, 0.8)
    detection_miss: float = 0.08
    detection_fp_rate: float = 0.3
    detection_confusion: float = 0.08
    odom_noise_m: float = 0.02
    odom_noise_rad: float = 0.004

    def check(self) -> None:
        """Refuse settings the simulator cannot honour."""
        check_range("cows", self.n_cows)
        check_range("duration", self.duration_s)
        if self.beams not in (16, 32):
            raise TrajkitError(f"--beams must be 16 or 32, got {self.beams}")
        if self.response not in RESPONSES:
            raise TrajkitError(f"unknown response model '{self.response}'; known: {', '.join(RESPONSES)}")
        check_range("response_strength", self.response_strength)
        if self.flight_zone_m <= 0:
            raise TrajkitError(f"flight_zone_m must be > 0, got {self.flight_zone_m}")
        fr = (self.calf_fraction, self.large_fraction, self.leader_fraction)
        if min(fr) < 0 or self.calf_fraction + self.large_fraction > 1 or self.leader_fraction > 1:
            raise TrajkitError(f"calf_fraction + large_fraction must be in 0..1 and leader_fraction in 0..1, got "
                               f"{self.calf_fraction}, {self.large_fraction}, {self.leader_fraction}")
        if self.graze_bout_s <= 0 or self.walk_bout_s <= 0:
            raise TrajkitError("graze_bout_s and walk_bout_s must be > 0")
        steps = self.odom_hz / self.lidar_hz
        cam = self.odom_hz / self.camera_hz
        if abs(steps - round(steps)) > 1e-9 or abs(cam - round(cam)) > 1e-9:
            raise TrajkitError("lidar_hz and camera_hz must divide odom_hz")
