"""Counterfactual replay: the same herd, from the same state, under different robot paths (issue 13).

A real herd cannot be replayed; the simulator can. `find_start` runs a world (`trajkit.sim.world.make_world`) with
its robot on its own waypoints until the robot comes close to the herd, recording the last `obs_len` grid steps of
every animal and of the robot (the history a model observes). `branch` then copies that world once per candidate
robot path (`copy.deepcopy`: the herd, its random stream and all) and drives the robot along each path, so the
futures differ only by the path: the same grazing noise, the same animals, the same state. `world_tracks` records a
world's ground truth as tracks for the shared table stages, the training data of models judged this way
(`truth_tracks` for the herd, its robot on the waypoint loop or on random manoeuvres, trajkit.sim.routes; the
planted world of trajkit.sim.planted is another ReplayWorld).

The herd is stepped at `SUBSTEPS` times the 15 Hz grid rate (60 Hz; the bag recorder steps at its odometry rate,
50 Hz, which does not divide into the grid); between grid points a candidate path is followed piecewise linearly at
the segment's constant velocity.

`AnalyticWorld` is a world whose answer is known in closed form (every animal moves by `gain` times the robot's
displacement, x_i(t) = x_i(0) + gain (r(t) - r(0))): the test case of the counterfactual metrics.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import pandas as pd

from trajkit.core.errors import TrajkitError
from trajkit.sim.routes import ManoeuvreRobot, ManoeuvreSettings, check_routes
from trajkit.sim.world import HerdConfig, World, make_world
from trajkit.table.schema import GRID_HZ

SUBSTEPS = 4
"""Simulation steps per 15 Hz grid step (60 Hz)."""

SENSE_RADIUS_M = 10.0
"""Animals within this distance of the robot are the agents of a window, for the truth tables and for the replayed
starts alike: every animal inside the 6.5 m flight zone and a margin (about 10-14 of 40 cows; a 15 m radius holds
about 24, and the full graph's cost grows with the square)."""


class ReplayWorld(Protocol):
    """What the replay needs of a world: its own motion, a step with a given robot, and where everyone is."""

    def advance(self, dt: float) -> None:
        """Step the robot along its own plan and the animals in response."""

    def advance_with(self, dt: float, robot_xy: np.ndarray, robot_vel: np.ndarray) -> None:
        """Step the animals with the robot at `robot_xy`, moving at `robot_vel`."""

    def animals(self) -> np.ndarray:
        """Animal positions [N, 2] (m)."""

    def robot_xy(self) -> np.ndarray:
        """The robot's position [2] (m)."""


class HerdReplay:
    """The herd simulator's world as a ReplayWorld."""

    def __init__(self, world: World) -> None:
        self.world = world

    def advance(self, dt: float) -> None:
        """World.step: the robot on its waypoints, then the herd."""
        self.world.step(dt)

    def advance_with(self, dt: float, robot_xy: np.ndarray, robot_vel: np.ndarray) -> None:
        """The herd's step with the robot placed by the caller."""
        w = self.world
        w.robot.xy, w.robot.vel = np.asarray(robot_xy, np.float64), np.asarray(robot_vel, np.float64)
        w.herd.step(dt, w.motion_rng, w.robot, w.response, w.cfg.flight_zone_m, w.cfg.paddock_half_m)

    def animals(self) -> np.ndarray:
        """Cow positions [N, 2]."""
        return self.world.herd.xy.copy()

    def robot_xy(self) -> np.ndarray:
        """Robot position [2]."""
        return self.world.robot.xy.copy()

    def flight_zones(self) -> np.ndarray:
        """Each cow's own flight-zone radius [N] (m): the setting times the animal's scale."""
        return self.world.cfg.flight_zone_m * np.asarray(self.world.herd.zone_scale, np.float64)


class AnalyticWorld:
    """Animals that move by `gain` times the robot's displacement and not otherwise, a robot driving at a constant
    velocity: x_i(t) = x_i(0) + gain (r(t) - r(0)) under any robot path, exactly (Euler steps of a piecewise-linear
    path are exact)."""

    def __init__(self, animals: np.ndarray, robot_xy: np.ndarray, robot_vel: np.ndarray, gain: float) -> None:
        self.xy = np.asarray(animals, np.float64).copy()
        self.r = np.asarray(robot_xy, np.float64).copy()
        self.v = np.asarray(robot_vel, np.float64).copy()
        self.gain = float(gain)

    def advance(self, dt: float) -> None:
        """The robot keeps its velocity; the animals follow its displacement."""
        self.advance_with(dt, self.r + self.v * dt, self.v)

    def advance_with(self, dt: float, robot_xy: np.ndarray, robot_vel: np.ndarray) -> None:
        """Move the animals by gain times the robot's displacement of this step."""
        new = np.asarray(robot_xy, np.float64)
        self.xy = self.xy + self.gain * (new - self.r)
        self.r = new.copy()

    def animals(self) -> np.ndarray:
        """Animal positions [N, 2]."""
        return self.xy.copy()

    def robot_xy(self) -> np.ndarray:
        """Robot position [2]."""
        return self.r.copy()


@dataclass
class Start:
    """A replayable state: the world at the last observed step t0 and what was observed up to it, on the grid:
    `animals` [N, obs_len, 2] and `robot` [obs_len, 2] (t0 last), `actual` [pred_len, 2] the robot's own next
    `pred_len` positions (its waypoint plan continued), `seed` and `t0_s` (seconds since the world began)."""

    world: ReplayWorld
    animals: np.ndarray
    robot: np.ndarray
    actual: np.ndarray
    seed: int
    t0_s: float

    def agents(self, radius_m: float = SENSE_RADIUS_M) -> np.ndarray:
        """Indices of the animals within `radius_m` of the robot at t0 (the window's agents)."""
        d = np.hypot(*(self.animals[:, -1] - self.robot[-1]).T)
        return np.flatnonzero(d <= radius_m)


def _grid_step(world: ReplayWorld) -> None:
    dt = 1.0 / (GRID_HZ * SUBSTEPS)
    for _ in range(SUBSTEPS):
        world.advance(dt)


def find_start(world: ReplayWorld, obs_len: int, pred_len: int, seed: int, near_m: float | np.ndarray,
               min_s: float = 3.0, max_s: float = 120.0) -> Start:
    """Run `world` on its own until, at least `min_s` seconds and `obs_len` steps in, an animal is within `near_m`
    (one radius, or one per animal) of the robot; that step is t0. The robot's own continuation over the next
    `pred_len` steps (`Start.actual`) is read from a copy, so the returned world is still at t0. TrajkitError if it
    never happens by `max_s`."""
    hist_a: list[np.ndarray] = [world.animals()]
    hist_r: list[np.ndarray] = [world.robot_xy()]
    first = max(obs_len - 1, int(math.ceil(min_s * GRID_HZ)))
    for k in range(1, int(max_s * GRID_HZ) + 1):
        _grid_step(world)
        hist_a.append(world.animals())
        hist_r.append(world.robot_xy())
        hist_a, hist_r = hist_a[-obs_len:], hist_r[-obs_len:]
        if k >= first and (np.hypot(*(hist_a[-1] - hist_r[-1]).T) <= near_m).any():
            ahead = copy.deepcopy(world)
            actual = []
            for _ in range(pred_len):
                _grid_step(ahead)
                actual.append(ahead.robot_xy())
            return Start(world=world, animals=np.stack(hist_a, axis=1), robot=np.stack(hist_r), actual=np.stack(actual),
                         seed=seed, t0_s=k / GRID_HZ)
    what = f"{near_m:g} m of" if np.ndim(near_m) == 0 else "the flight zone of"
    raise TrajkitError(f"seed {seed}: the robot never came within {what} an animal in {max_s:g} s")


def follow(world: ReplayWorld, p0: np.ndarray, points: np.ndarray, stop: Callable[[np.ndarray], bool] | None = None
           ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Drive the robot of `world` from `p0` through `points` [K, 2] (one per grid step), piecewise linearly at each
    segment's constant velocity, SUBSTEPS herd steps per grid step; yield (robot position, animals [N, 2]) at each
    grid point, ending after the first point for which `stop(position)` holds."""
    dt = 1.0 / (GRID_HZ * SUBSTEPS)
    prev = np.asarray(p0, np.float64)
    for target in np.asarray(points, np.float64):
        vel = (target - prev) * GRID_HZ
        for s in range(1, SUBSTEPS + 1):
            world.advance_with(dt, prev + vel * (s * dt), vel)
        prev = target
        yield target.copy(), world.animals()
        if stop is not None and stop(target):
            return


def branch(start: Start, paths: np.ndarray) -> np.ndarray:
    """The animals' true futures [P, N, pred_len, 2] under each robot path of `paths` [P, pred_len, 2] (grid
    steps after t0), each from an independent copy of the world at t0 (the start itself is not changed)."""
    paths = np.asarray(paths, np.float64)
    if paths.ndim != 3 or paths.shape[2] != 2:
        raise TrajkitError(f"robot paths must be [P, pred_len, 2], got shape {paths.shape}")
    out = np.zeros((paths.shape[0], len(start.animals), paths.shape[1], 2))
    for p, path in enumerate(paths):
        for k, (_, animals) in enumerate(follow(copy.deepcopy(start.world), start.robot[-1], path)):
            out[p, :, k] = animals
    return out


HERD_WARMUP_S = 10.0
"""A herd start is at least this far into its world: the herd begins at rest, placed at random, and needs a few
seconds to be a herd that grazes, walks and follows (the truth tables span 120 s from rest)."""


def herd_start(cfg: HerdConfig, obs_len: int, pred_len: int, near_m: float | None = None,
               routes: str = "waypoints") -> Start:
    """`find_start` on the herd world of `cfg` (seeded; its robot on `routes`, `herd_world`): t0 is the first step,
    HERD_WARMUP_S in, with the robot inside a cow's own flight zone (so the paths differ in the response they
    cause), or within `near_m` of one."""
    world = herd_world(cfg, routes)
    near = world.flight_zones() if near_m is None else near_m
    return find_start(world, obs_len, pred_len, cfg.seed, near, min_s=HERD_WARMUP_S, max_s=cfg.duration_s)


def random_waypoints(rng: np.random.Generator, n: int = 12, radius_m: float = 22.0) -> list[tuple[float, float]]:
    """A robot route of `n` points drawn uniformly in a disc of `radius_m` (the herd's area and a margin): varied
    approaches to the herd, for training data whose robot does more than one loop."""
    r = radius_m * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(0, 2 * math.pi, size=n)
    return [(float(x), float(y)) for x, y in zip(r * np.cos(a), r * np.sin(a), strict=True)]


def world_tracks(world: ReplayWorld, duration_s: float, dataset: str, scene: str, radius_m: float = SENSE_RADIUS_M,
                 agent_type: str = "cow") -> pd.DataFrame:
    """The ground truth of `world` run on its own for `duration_s` on the 15 Hz grid as tracks
    (trajkit.table.stages.TRACK_COLUMNS): the robot (controlled) at every step, each animal (`agent_type`) at the
    steps it is within `radius_m` of the robot. Simulated at SUBSTEPS x 15 Hz without sensors."""
    n = int(round(duration_s * GRID_HZ))
    first = world.animals()
    cows = np.zeros((n, len(first), 2))
    robot = np.zeros((n, 2))
    for k in range(n):
        if k:
            _grid_step(world)
        cows[k], robot[k] = world.animals(), world.robot_xy()
    near = np.hypot(*(cows - robot[:, None]).transpose(2, 0, 1)) <= radius_m  # [n, N]
    kk, ii = np.nonzero(near)
    t = np.arange(n) / GRID_HZ
    rows = {"dataset": np.full(len(kk) + n, dataset, object), "scene": np.full(len(kk) + n, scene, object),
            "agent_id": np.r_[ii, np.full(n, len(first))],
            "agent_type": np.r_[np.full(len(kk), agent_type, object), np.full(n, "robot", object)],
            "controlled": np.r_[np.zeros(len(kk), bool), np.ones(n, bool)], "t": np.r_[t[kk], t],
            "x": np.r_[cows[kk, ii, 0], robot[:, 0]], "y": np.r_[cows[kk, ii, 1], robot[:, 1]]}
    return pd.DataFrame(rows)


def herd_world(cfg: HerdConfig, routes: str = "waypoints") -> HerdReplay:
    """The herd world of `cfg` as a ReplayWorld, its robot on the waypoints of `cfg` or (`routes` = "manoeuvres")
    driving random manoeuvres (trajkit.sim.routes) from a stream of the seed's own, in the herd's 22 m disc."""
    world = make_world(cfg)
    if check_routes(routes) == "manoeuvres":
        world.robot = ManoeuvreRobot(np.random.default_rng([cfg.seed, 13]), ManoeuvreSettings(area_m=22.0))
    return HerdReplay(world)


def truth_tracks(cfg: HerdConfig, dataset: str = "herd_truth", scene: str | None = None,
                 radius_m: float = SENSE_RADIUS_M, routes: str = "waypoints") -> pd.DataFrame:
    """The ground truth of the herd world of `cfg` (`herd_world`, its robot on `routes`) as tracks (`world_tracks`):
    the robot at every step, each cow at the steps it is within `radius_m` of it."""
    return world_tracks(herd_world(cfg, routes), cfg.duration_s, dataset, scene or f"seed{cfg.seed}", radius_m)


def scenario_config(base: HerdConfig, seed: int, varied_route: bool = True) -> HerdConfig:
    """`base` with `seed`, and (with `varied_route`) a random robot route drawn from the seed."""
    wps = random_waypoints(np.random.default_rng([seed, 7])) if varied_route else base.waypoints
    return replace(base, seed=seed, waypoints=wps)
