"""The planted response (issue 22, item 4): a world whose agents respond to the robot in a known closed form that
ResponseRNN's input can express, so a model that reads the robot's plan must be able to learn it.

ResponseRNN reads, at observed step t, the agents' positions X^t and the robot's next planned position R^{t+1}.
Here, on the 15 Hz grid, every agent i moves from t to t+1 by

    x_i^{t+1} = x_i^t + h (v_i^t + k (home_i - x_i^t) + gain * max(0, radius - d_i) * (x_i^t - R^{t+1}) / d_i)

with h = 1/15 s, d_i = |x_i^t - R^{t+1}|, v_i an Ornstein-Uhlenbeck drift of its own (`drift_mps` per axis, time
constant `drift_tau_s`; grazing), k = `home_rate` a weak pull back to where it began, and the last term the planted
push (`trajkit.sim.behaviour.linear_push`): straight away from where the robot will be next, `gain` (1/s) times how
far inside `radius` (m) it is. No response to the robot further ahead is planted: the model's input cannot see it.
The drift's noise is drawn the same way whatever the robot does, so two robot paths from one state differ only by
the push. The robot drives random manoeuvres (trajkit.sim.routes: stops, turns and speed changes at random times)
with an unsteady drive on top (`ROBOT_JITTER`, about 5 cm a step), so its next position cannot be predicted from its
past, not even between manoeuvres, and the response is learned from R^{t+1} itself.

`PlantedWorld` is a ReplayWorld (trajkit.sim.counterfactual): `find_start`, `branch` and `world_tracks` replay and
record it as they do the herd; the agents move once per grid step, at the last of its SUBSTEPS, when the robot is at
R^{t+1}.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.sim.behaviour import linear_push
from trajkit.sim.counterfactual import SUBSTEPS, Start, find_start
from trajkit.sim.routes import ManoeuvreRobot, ManoeuvreSettings
from trajkit.table.schema import GRID_HZ

ROBOT_JITTER = 0.2
"""The planted robot's unsteady drive (m per square-root second; routes.ManoeuvreSettings.jitter): about 5 cm a grid
step that its past cannot foretell. Without it the robot moves a few centimetres a step along a smooth route, the
push at t+1 is nearly the push at t, and "the next step is the last step" explains a pushed agent's motion so well
that the plan is worth too little likelihood to be learned in minutes (docs/counterfactual.md)."""


@dataclass(frozen=True)
class PlantedConfig:
    """The planted world (module docstring): `n_agents` placed uniformly within `spread_m` of the origin, the push
    (`radius_m`, `gain`), the agents' own motion (`drift_mps`, `drift_tau_s`, `home_rate`) and the robot's
    manoeuvres (`route`, inside `route.area_m` of the origin). Seeded: one seed, one world."""

    n_agents: int = 4
    radius_m: float = 3.0
    gain: float = 1.0
    spread_m: float = 3.5
    drift_mps: float = 0.03
    drift_tau_s: float = 2.0
    home_rate: float = 0.05
    duration_s: float = 120.0
    seed: int = 0
    route: ManoeuvreSettings = field(default_factory=lambda: ManoeuvreSettings(
        area_m=4.5, mean_gap_s=1.5, turn_rate=2.0, accel=4.0, jitter=ROBOT_JITTER))

    def check(self) -> None:
        """Refuse settings the world cannot honour."""
        if not 1 <= self.n_agents <= 200:
            raise TrajkitError(f"--agents must be in 1..200, got {self.n_agents}")
        check_range("planted_duration", self.duration_s)
        if min(self.radius_m, self.spread_m, self.drift_tau_s) <= 0 or min(self.gain, self.drift_mps,
                                                                             self.home_rate) < 0:
            raise TrajkitError("planted radius_m, spread_m and drift_tau_s must be > 0, gain, drift_mps and "
                               "home_rate >= 0")
        self.route.check()


class PlantedWorld:
    """The planted world as a ReplayWorld: agents moving by the module docstring's rule, a manoeuvring robot."""

    def __init__(self, cfg: PlantedConfig) -> None:
        cfg.check()
        self.cfg = cfg
        place_ss, motion_ss, route_ss = np.random.SeedSequence([cfg.seed, 22]).spawn(3)
        place = np.random.default_rng(place_ss)
        r = cfg.spread_m * np.sqrt(place.uniform(size=cfg.n_agents))
        a = place.uniform(-math.pi, math.pi, size=cfg.n_agents)
        self.xy = np.column_stack([r * np.cos(a), r * np.sin(a)])
        self.home = self.xy.copy()
        self.v = place.normal(0.0, cfg.drift_mps, size=(cfg.n_agents, 2))
        self.rng = np.random.default_rng(motion_ss)
        self.robot = ManoeuvreRobot(np.random.default_rng(route_ss), cfg.route)
        self.substep = 0

    def advance(self, dt: float) -> None:
        """The robot on its own manoeuvres, then the agents."""
        self.robot.step(dt)
        self.advance_with(dt, self.robot.xy, self.robot.vel)

    def advance_with(self, dt: float, robot_xy: np.ndarray, robot_vel: np.ndarray) -> None:
        """One substep with the robot at `robot_xy`; at the last substep of a grid step (the robot at R^{t+1}) the
        agents take their grid step."""
        self.substep += 1
        if self.substep < SUBSTEPS:
            return
        self.substep = 0
        c, h = self.cfg, 1.0 / GRID_HZ
        keep = math.exp(-h / c.drift_tau_s)
        noise = self.rng.standard_normal(self.xy.shape)
        push = linear_push(self.xy, robot_xy, c.radius_m, c.gain)
        self.xy = self.xy + h * (self.v + c.home_rate * (self.home - self.xy) + push)
        self.v = keep * self.v + math.sqrt(1.0 - keep**2) * c.drift_mps * noise

    def animals(self) -> np.ndarray:
        """Agent positions [N, 2] (m)."""
        return self.xy.copy()

    def robot_xy(self) -> np.ndarray:
        """The robot's position [2] (m)."""
        return self.robot.xy.copy()


PLANTED_WARMUP_S = 5.0
"""A planted start is at least this far into its world, plus a seeded 0-30 s, so the starts vary in time."""


def planted_start(cfg: PlantedConfig, obs_len: int, pred_len: int) -> Start:
    """`find_start` on the planted world of `cfg`: t0 is the first step, PLANTED_WARMUP_S plus a seeded 0-30 s in,
    with an agent inside the push radius of the robot."""
    min_s = PLANTED_WARMUP_S + float(np.random.default_rng([cfg.seed, 5]).uniform(0.0, 30.0))
    return find_start(PlantedWorld(cfg), obs_len, pred_len, cfg.seed, cfg.radius_m, min_s=min_s,
                      max_s=max(cfg.duration_s, min_s + 30.0))


def planted_config(base: PlantedConfig, seed: int) -> PlantedConfig:
    """`base` with `seed`."""
    return replace(base, seed=seed)
