"""The simulated world: paddock terrain, static objects, the robot (body, sensor mounts, motion), the herd and its
response to the robot, built from the settings by `make_world`; the sensors and the bag recorder build on it.

The settings live in trajkit.sim.config, the bodies in trajkit.sim.bodies, the herd's motion in
trajkit.sim.animals and the response models in trajkit.sim.behaviour; their public names are re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from trajkit.core.errors import TrajkitError
from trajkit.robot import poses
from trajkit.sim.animals import Herd, WorldObject
from trajkit.sim.behaviour import (
    RESPONSES,
    HerdResponse,
    PointOfBalanceResponse,
    ResponseModel,
    flight_zone_response,
    no_response,
)
from trajkit.sim.bodies import BODY_KINDS, Bodies, Primitives
from trajkit.sim.config import HerdConfig
from trajkit.sim.routes import ManoeuvreRobot

__all__ = ["BODY_KINDS", "BODY_MAX", "BODY_MIN", "RESPONSES", "STATIC_KINDS", "T_BASE_CAMERA", "T_BASE_LIDAR",
           "T_CAMERA_OPTICAL", "Bodies", "Herd", "HerdConfig", "HerdResponse", "PointOfBalanceResponse", "Primitives",
           "ResponseModel", "Robot", "Terrain", "World", "WorldObject", "default_waypoints", "flight_zone_response",
           "make_world", "no_response", "place_statics", "robot_pose", "static_primitives"]

# Robot body (base_link frame) and sensor mounts. The LiDAR sits above the body, slightly yawed, so its rear,
# lower beams hit the body (cropped by the pipeline); the camera looks forward, pitched down a little.
BODY_MIN = np.array([-0.85, -0.45, 0.05])
BODY_MAX = np.array([0.55, 0.45, 0.85])
T_BASE_LIDAR = poses.se3(Rotation.from_euler("z", 0.05).as_matrix(), np.array([0.30, 0.0, 1.00]))
T_BASE_CAMERA = poses.se3(Rotation.from_euler("y", math.radians(6.0)).as_matrix(), np.array([0.50, 0.0, 0.90]))
T_CAMERA_OPTICAL = poses.se3(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.zeros(3))

STATIC_KINDS = {"tree": (np.array([0.35, 0.35, 2.6]), 1.4), "trough": (np.array([1.2, 0.40, 0.32]), 0.30)}
"""Static object kinds: (ellipsoid semi-axes, centre height above the ground), both in metres."""

class Terrain:
    """Uneven ground: a plane slope plus Gaussian bumps, so a single plane is not quite right."""

    def __init__(self, rng: np.random.Generator, cfg: HerdConfig) -> None:
        self.slope = np.asarray(cfg.slope, np.float64)
        n = cfg.n_bumps
        self.c = rng.uniform(-35.0, 35.0, size=(n, 2))
        self.amp = rng.uniform(-1.0, 1.0, size=n) * cfg.bump_height_m
        self.sig = rng.uniform(4.0, 9.0, size=n)

    def height(self, xy: np.ndarray) -> np.ndarray:
        """Ground height (m) at (N, 2) points."""
        h, _ = self.height_grad(xy)
        return h

    def height_grad(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground height and its gradient (N, 2) at (N, 2) points."""
        d = xy[:, None, :] - self.c[None]
        e = self.amp * np.exp(-0.5 * (d**2).sum(-1) / self.sig**2)
        h = xy @ self.slope + e.sum(1)
        g = self.slope - (e[..., None] * d / (self.sig**2)[None, :, None]).sum(1)
        return h, g


def place_statics(rng: np.random.Generator, terrain: Terrain, cfg: HerdConfig) -> list[WorldObject]:
    """Trees and troughs at 8-24 m from the paddock centre, standing on the ground, so cows move around them."""
    statics: list[WorldObject] = []
    for kind, n in (("tree", cfg.n_trees), ("trough", cfg.n_troughs)):
        axes, zc = STATIC_KINDS[kind]
        for j in range(n):
            r = rng.uniform(8.0, 24.0)
            a = rng.uniform(0, 2 * math.pi)
            xy = np.array([r * math.cos(a), r * math.sin(a)])
            centre = np.array([xy[0], xy[1], terrain.height(xy[None])[0] + zc])
            statics.append((f"{kind}_{j}", kind, centre, float(rng.uniform(-math.pi, math.pi)), axes))
    return statics


def static_primitives(statics: list[WorldObject]) -> Primitives:
    """The static objects as ellipsoids for the sensors (owner j = static object j)."""
    return Primitives(np.array([s[2] for s in statics]).reshape(-1, 3), np.array([s[3] for s in statics]),
                      np.array([s[4] for s in statics]).reshape(-1, 3), np.arange(len(statics)))


def robot_pose(terrain: Terrain, xy: np.ndarray, yaw: float) -> np.ndarray:
    """The base_link pose resting on the ground at `xy` heading `yaw` (roll and pitch follow the slope)."""
    h, g = terrain.height_grad(xy[None])
    n = np.array([-g[0, 0], -g[0, 1], 1.0])
    n /= np.linalg.norm(n)
    f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    f = f - n * (f @ n)
    f /= np.linalg.norm(f)
    left = np.cross(n, f)
    return poses.se3(np.stack([f, left, n], axis=1), np.array([xy[0], xy[1], h[0]]))


def default_waypoints(rng: np.random.Generator) -> np.ndarray:
    """A loop that enters the herd, crosses it and circles it (metres, paddock frame), with a little jitter."""
    base = np.array([(-16, -3), (-8, -2), (2, 3), (12, -5), (8, -14), (-4, -11), (-12, 1), (-5, 11), (8, 10),
                     (16, 1), (10, -9), (-2, -3), (-14, -8), (-20, 4)], dtype=np.float64)
    return base + rng.normal(0.0, 1.0, size=base.shape)


class Robot:
    """Drives its waypoints in a loop at a per-leg speed in [min, max] m/s with a turn-rate limit."""

    def __init__(self, waypoints: np.ndarray, rng: np.random.Generator, speeds: tuple[float, float]) -> None:
        self.wp = np.asarray(waypoints, np.float64)
        if self.wp.ndim != 2 or self.wp.shape[1] != 2 or len(self.wp) < 2:
            raise TrajkitError("waypoints must be a list of at least two (x, y) pairs")
        self.speeds = rng.uniform(speeds[0], speeds[1], size=len(self.wp))
        self.xy = self.wp[0].copy()
        self.k = 1
        d = self.wp[1] - self.wp[0]
        self.yaw = math.atan2(d[1], d[0])
        self.vel = np.zeros(2)

    def step(self, dt: float) -> None:
        """Advance by dt seconds."""
        d = self.wp[self.k] - self.xy
        if np.hypot(*d) < 1.5:
            self.k = (self.k + 1) % len(self.wp)
            d = self.wp[self.k] - self.xy
        want = math.atan2(d[1], d[0])
        err = (want - self.yaw + math.pi) % (2 * math.pi) - math.pi
        self.yaw += float(np.clip(err, -0.7 * dt, 0.7 * dt))
        speed = self.speeds[self.k] * max(0.3, math.cos(err))
        self.vel = speed * np.array([math.cos(self.yaw), math.sin(self.yaw)])
        self.xy = self.xy + self.vel * dt


@dataclass
class World:
    """One simulated paddock without its sensors: terrain, static objects, the herd, the robot and the random
    streams, built by `make_world` from the settings alone, so the recorder and the counterfactual replay
    (trajkit.sim.counterfactual) start from the same herd for the same seed."""

    cfg: HerdConfig
    terrain: Terrain
    statics: list[WorldObject]
    obstacles: np.ndarray
    herd: Herd
    robot: Robot | ManoeuvreRobot  # the waypoint loop, or random manoeuvres (trajkit.sim.routes)
    response: ResponseModel
    motion_rng: np.random.Generator
    sensor_rng: np.random.Generator

    def step(self, dt: float) -> None:
        """Advance the robot along its waypoints, then the herd in response, by dt seconds."""
        self.robot.step(dt)
        self.herd.step(dt, self.motion_rng, self.robot, self.response, self.cfg.flight_zone_m, self.cfg.paddock_half_m)


def make_world(cfg: HerdConfig, response: ResponseModel | None = None) -> World:
    """The world of `cfg` (checked): the seed's four streams (herd placement, motion noise, sensors, robot path)
    drawn in a fixed order, so one seed is one herd, one robot path and one noise sequence."""
    cfg.check()
    herd_ss, motion_ss, sensor_ss, path_ss = np.random.SeedSequence(cfg.seed).spawn(4)
    herd_rng = np.random.default_rng(herd_ss)
    path_rng = np.random.default_rng(path_ss)
    terrain = Terrain(herd_rng, cfg)
    statics = place_statics(herd_rng, terrain, cfg)
    obstacles = np.array([s[2][:2] for s in statics]).reshape(-1, 2)
    herd = Herd(cfg, herd_rng, obstacles)
    wps = np.asarray(cfg.waypoints, np.float64) if cfg.waypoints is not None else default_waypoints(path_rng)
    robot = Robot(wps, path_rng, cfg.robot_speed_mps)
    return World(cfg=cfg, terrain=terrain, statics=statics, obstacles=obstacles, herd=herd, robot=robot,
                 response=response or RESPONSES[cfg.response], motion_rng=np.random.default_rng(motion_ss),
                 sensor_rng=np.random.default_rng(sensor_ss))
