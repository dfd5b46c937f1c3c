"""A herd simulator that records real ROS bags with ground truth, so the ARATH perception pipeline is measured.

A paddock with uneven ground (slope + smooth bumps), a herd of cows (grazing random walk, cohesion, alignment,
separation, and a swappable response to the robot), a robot driving waypoints on the ground, and its sensors:
a ray-cast spinning LiDAR (cows and static objects as ellipsoids, the robot's own body in the scan), 2D cow
detections of a forward pinhole camera (box noise, misses, class confusion, false positives), CameraInfo,
tf_static and 50 Hz odometry with noise. Ground truth of every object goes in `/truth/objects` (at scan stamps)
and `/truth/robot`. Three independent random streams (herd, motion, sensors) come from the seed, so the same
initial herd can be replayed under a different robot path or response model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from trajkit.core.errors import TrajkitError
from trajkit.core.progress import progress
from trajkit.robot import poses
from trajkit.robot.bags import BagWriter, header, make, xyz_to_cloud

T0_NS = 1_700_000_000 * 1_000_000_000
"""Bag clock at simulation time 0 (an arbitrary epoch, as in a real recording)."""

TOPICS = {
    "cloud": "/velodyne_points",
    "detections": "/camera/detections",
    "camera_info": "/camera/camera_info",
    "odom": "/odom",
    "tf_static": "/tf_static",
    "truth_objects": "/truth/objects",
    "truth_robot": "/truth/robot",
}
FRAMES = {"odom": "odom", "base": "base_link", "lidar": "velodyne", "camera": "camera_link",
          "optical": "camera_optical_frame"}

# Robot body (base_link frame) and sensor mounts. The LiDAR sits above the body, slightly yawed, so its rear,
# lower beams hit the body (cropped by the pipeline); the camera looks forward, pitched down a little.
BODY_MIN = np.array([-0.85, -0.45, 0.05])
BODY_MAX = np.array([0.55, 0.45, 0.85])
T_BASE_LIDAR = poses.se3(Rotation.from_euler("z", 0.05).as_matrix(), np.array([0.30, 0.0, 1.00]))
T_BASE_CAMERA = poses.se3(Rotation.from_euler("y", math.radians(6.0)).as_matrix(), np.array([0.50, 0.0, 0.90]))
T_CAMERA_OPTICAL = poses.se3(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.zeros(3))
IMAGE_W, IMAGE_H = 1280, 720
K_CAMERA = np.array([[620.0, 0.0, 640.0], [0.0, 620.0, 360.0], [0.0, 0.0, 1.0]])
D_CAMERA = np.array([-0.04, 0.01, 0.0, 0.0, 0.0])

COW_AXES = np.array([1.15, 0.40, 0.38])  # ellipsoid semi-axes (m): a 2.3 m long, 0.8 m wide body
COW_CENTRE_HEIGHT = 0.95
STATIC_KINDS = {"tree": (np.array([0.35, 0.35, 2.6]), 1.4), "trough": (np.array([1.2, 0.40, 0.32]), 0.30)}


@dataclass
class HerdConfig:
    """Everything the simulator needs; seeded and deterministic."""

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
    response: str = "flight_zone"
    flight_zone_m: float = 6.5
    detection_miss: float = 0.08
    detection_fp_rate: float = 0.3
    detection_confusion: float = 0.08
    odom_noise_m: float = 0.02
    odom_noise_rad: float = 0.004
    extra: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        """Refuse settings the simulator cannot honour."""
        if not 1 <= self.n_cows <= 500:
            raise TrajkitError(f"--cows must be in 1..500, got {self.n_cows}")
        if self.duration_s <= 0.5:
            raise TrajkitError(f"--duration must be > 0.5 s, got {self.duration_s}")
        if self.beams not in (16, 32):
            raise TrajkitError(f"--beams must be 16 or 32, got {self.beams}")
        if self.response not in RESPONSES:
            raise TrajkitError(f"unknown response model '{self.response}'; known: {', '.join(RESPONSES)}")
        steps = self.odom_hz / self.lidar_hz
        cam = self.odom_hz / self.camera_hz
        if abs(steps - round(steps)) > 1e-9 or abs(cam - round(cam)) > 1e-9:
            raise TrajkitError("lidar_hz and camera_hz must divide odom_hz")


# --- response models: how a cow reacts to the robot --------------------------------------------------------------

ResponseModel = Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]
"""(cow_xy [N,2], robot_xy [2], robot_vel [2], flight_zone_m) -> added cow velocity [N,2] in m/s."""


def flight_zone_response(cow_xy: np.ndarray, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
    """Inside the flight zone a cow moves straight away from the robot, faster the closer it is and the more
    the robot heads at it: speed = 1.6 m/s * (1 - d / zone) * (0.4 + heading), heading = cos(angle between the
    robot's velocity and the robot->cow ray), clipped to [0, 1], times the robot's speed in m/s (capped at 1.5)."""
    rel = cow_xy - robot_xy
    d = np.linalg.norm(rel, axis=1)
    u = rel / np.maximum(d, 1e-6)[:, None]
    closeness = np.clip(1.0 - d / zone_m, 0.0, 1.0)
    speed = float(np.linalg.norm(robot_vel))
    heading = np.clip(u @ robot_vel / max(speed, 1e-6), 0.0, 1.0) * min(speed, 1.5)
    return u * (1.6 * closeness * (0.4 + heading))[:, None]


def no_response(cow_xy: np.ndarray, robot_xy: np.ndarray, robot_vel: np.ndarray, zone_m: float) -> np.ndarray:
    """Cows ignore the robot (a baseline to compare responses against)."""
    return np.zeros_like(cow_xy)


RESPONSES: dict[str, ResponseModel] = {"flight_zone": flight_zone_response, "none": no_response}


# --- the world ----------------------------------------------------------------------------------------------------


class Terrain:
    """Uneven ground: a plane slope plus Gaussian bumps, so a single plane is not quite right."""

    def __init__(self, rng: np.random.Generator, cfg: HerdConfig):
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


def _robot_pose(terrain: Terrain, xy: np.ndarray, yaw: float) -> np.ndarray:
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

    def __init__(self, waypoints: np.ndarray, rng: np.random.Generator, speeds: tuple[float, float]):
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


class Herd:
    """Cow positions, velocities and headings with grazing, cohesion, alignment, separation and a response."""

    def __init__(self, cfg: HerdConfig, rng: np.random.Generator, obstacles: np.ndarray):
        self.n = cfg.n_cows
        pts: list[np.ndarray] = []
        tries = 0
        radius = cfg.herd_radius_m * math.sqrt(max(self.n, 1) / 40.0)
        while len(pts) < self.n:
            tries += 1
            if tries > 200000:
                raise TrajkitError(f"cannot place {self.n} cows in a {radius:.0f} m herd")
            r = radius * math.sqrt(rng.uniform())
            a = rng.uniform(0, 2 * math.pi)
            p = np.array([r * math.cos(a), r * math.sin(a)])
            if pts and np.min(np.linalg.norm(np.array(pts) - p, axis=1)) < 3.0:
                continue
            if len(obstacles) and np.min(np.linalg.norm(obstacles - p, axis=1)) < 3.0:
                continue
            pts.append(p)
        self.xy = np.array(pts)
        self.yaw = rng.uniform(-math.pi, math.pi, size=self.n)
        self.vel = np.zeros((self.n, 2))
        self.graze = np.zeros((self.n, 2))
        self.scale = rng.uniform(0.9, 1.1, size=self.n)
        self.obstacles = obstacles

    def step(self, dt: float, rng: np.random.Generator, robot: Robot, response: ResponseModel, zone: float,
             bound: float) -> None:
        """Advance the herd by dt seconds."""
        self.graze += -0.4 * self.graze * dt + 0.12 * math.sqrt(dt) * rng.normal(size=self.graze.shape)
        rel = self.xy[:, None, :] - self.xy[None, :, :]
        d = np.linalg.norm(rel, axis=2) + np.eye(self.n) * 1e9
        close = d < 3.0
        sep = (rel / d[..., None] * (np.where(close, 3.0 - d, 0.0))[..., None]).sum(1) * 0.8
        near = d < 20.0
        cnt = np.maximum(near.sum(1), 1)
        centre = (near[..., None] * self.xy[None]).sum(1) / cnt[:, None]
        to_c = centre - self.xy
        dc = np.linalg.norm(to_c, axis=1, keepdims=True)
        coh = np.where(dc > 10.0, 0.03 * to_c, 0.0) * (near.sum(1) > 0)[:, None]
        nb = d < 6.0
        nbc = nb.sum(1)
        mean_v = (nb[..., None] * self.vel[None]).sum(1) / np.maximum(nbc, 1)[:, None]
        align = np.where((nbc > 0)[:, None], 0.3 * mean_v, 0.0)
        desired = self.graze + sep + coh + align + response(self.xy, robot.xy, robot.vel, zone)
        if len(self.obstacles):
            ro = self.xy[:, None, :] - self.obstacles[None]
            do = np.linalg.norm(ro, axis=2)
            push = np.where(do < 2.5, 2.5 - do, 0.0)
            desired += (ro / np.maximum(do, 1e-6)[..., None] * push[..., None]).sum(1)
        desired += np.where(np.abs(self.xy) > bound, -np.sign(self.xy) * (np.abs(self.xy) - bound), 0.0)
        self.vel += (desired - self.vel) * min(1.0, dt / 0.6)
        sp = np.linalg.norm(self.vel, axis=1, keepdims=True)
        self.vel = np.where(sp > 2.5, self.vel / sp * 2.5, self.vel)
        self.xy = self.xy + self.vel * dt
        moving = sp[:, 0] > 0.15
        want = np.arctan2(self.vel[:, 1], self.vel[:, 0])
        err = (want - self.yaw + math.pi) % (2 * math.pi) - math.pi
        self.yaw = np.where(moving, self.yaw + np.clip(err, -1.2 * dt, 1.2 * dt), self.yaw)


# --- sensors ------------------------------------------------------------------------------------------------------


class Lidar:
    """A spinning multi-beam LiDAR ray-cast against the terrain, ellipsoids and the robot's own body."""

    def __init__(self, cfg: HerdConfig):
        lo, hi = (-15.0, 15.0) if cfg.beams == 16 else (-25.0, 15.0)
        self.elev = np.radians(np.linspace(lo, hi, cfg.beams))
        self.az = np.arange(cfg.azimuths) * (2 * math.pi / cfg.azimuths)
        ce, se = np.cos(self.elev)[:, None], np.sin(self.elev)[:, None]
        self.dirs = np.stack([ce * np.cos(self.az)[None], ce * np.sin(self.az)[None],
                              np.broadcast_to(se, (cfg.beams, cfg.azimuths))], axis=-1)  # (B, A, 3) lidar frame
        self.cfg = cfg
        # the robot body in the lidar frame: slab test once, the mount is rigid
        d_b = self.dirs.reshape(-1, 3) @ T_BASE_LIDAR[:3, :3].T
        o_b = T_BASE_LIDAR[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (BODY_MIN - o_b) / d_b
            t2 = (BODY_MAX - o_b) / d_b
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (tmax >= tmin) & (tmax > 0)
        self.body_range = np.where(hit, np.maximum(tmin, 0.0), np.inf)

    def scan(self, t_world_lidar: np.ndarray, terrain: Terrain, ellipsoids: list[tuple[np.ndarray, float, np.ndarray]],
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (B*A, 3) in the lidar frame (NaN = no return), intensities, and per object the number of
        returns it produced (its visibility), for one instantaneous sweep."""
        cfg = self.cfg
        b, a = self.dirs.shape[:2]
        dl = self.dirs.reshape(-1, 3)
        r = self.body_range.copy()
        dw = dl @ t_world_lidar[:3, :3].T
        o = t_world_lidar[:3, 3]
        inten = np.full(len(dl), 10.0, np.float32)
        who = np.full(len(dl), -1, np.int64)
        # ground: Newton's method on z(t) - h(xy(t)) along each downward ray
        down = np.flatnonzero(dw[:, 2] < 0.03)
        d = dw[down]
        h0 = terrain.height(o[None, :2])[0]
        t = np.clip((o[2] - h0) / np.maximum(-d[:, 2], 0.02), 0.1, cfg.lidar_max_range_m)
        f = np.zeros(len(d))
        for _ in range(6):
            p = o[:2] + t[:, None] * d[:, :2]
            h, g = terrain.height_grad(p)
            f = o[2] + t * d[:, 2] - h
            fp = d[:, 2] - (g * d[:, :2]).sum(1)
            t = np.clip(t - f / np.minimum(fp, -1e-3), 0.05, 2 * cfg.lidar_max_range_m)
        ok = (np.abs(f) < 0.02) & (t < cfg.lidar_max_range_m)
        r[down[ok]] = np.minimum(r[down[ok]], t[ok])
        # ellipsoids: only the azimuth columns each can occupy
        t_lw = poses.inv(t_world_lidar)
        for oi, (centre, yaw, axes) in enumerate(ellipsoids):
            cl = t_lw[:3, :3] @ centre + t_lw[:3, 3]
            dist = math.hypot(cl[0], cl[1])
            if dist > 50.0 or dist < 0.3:
                continue
            half = math.asin(min(1.0, (axes.max() + 0.3) / dist))
            a0 = math.atan2(cl[1], cl[0])
            lo_col = math.floor((a0 - half) / (2 * math.pi) * a)
            cols = np.arange(lo_col, math.ceil((a0 + half) / (2 * math.pi) * a) + 1) % a
            idx = (np.arange(b)[:, None] * a + cols[None]).reshape(-1)
            cy, sy = math.cos(yaw), math.sin(yaw)
            m = np.array([[cy, sy, 0.0], [-sy, cy, 0.0], [0.0, 0.0, 1.0]]) / axes[:, None]
            oo = m @ (o - centre)
            dd = dw[idx] @ m.T
            qa = (dd * dd).sum(1)
            qb = dd @ oo
            qc = oo @ oo - 1.0
            disc = qb * qb - qa * qc
            hit = disc > 0
            th = (-qb[hit] - np.sqrt(disc[hit])) / qa[hit]
            ih = idx[hit]
            closer = (th > 0) & (th < r[ih])
            r[ih[closer]] = th[closer]
            inten[ih[closer]] = 60.0
            who[ih[closer]] = oi
        ret = np.isfinite(r) & (r < cfg.lidar_max_range_m) & (rng.uniform(size=len(r)) > cfg.dropout)
        rr = np.where(ret, r, 0.0) + rng.normal(0.0, cfg.range_noise_m, size=len(r))
        pts = dl * rr[:, None]
        pts[~ret] = np.nan
        inten = inten + rng.uniform(0, 20, size=len(r)).astype(np.float32)
        seen = np.bincount(who[ret & (who >= 0)], minlength=len(ellipsoids))
        return pts.astype(np.float32), inten.astype(np.float32), seen


_SPHERE = np.array([[math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e)]
                    for e in np.radians([-60, -25, 0, 25, 60]) for a in np.radians(np.arange(0, 360, 30))]
                   + [[0, 0, 1.0], [0, 0, -1.0]])


def _box_overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of box a (x0, y0, x1, y1) covered by box b."""
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    area = max((a[2] - a[0]) * (a[3] - a[1]), 1e-9)
    return w * h / area


def camera_detections(t_world_optical: np.ndarray, cows: Herd, terrain: Terrain, cfg: HerdConfig,
                      rng: np.random.Generator) -> list[tuple[np.ndarray, str, float]]:
    """Noisy cow boxes (x0, y0, x1, y1), class and score as an SSD-like detector would report them."""
    t_ow = poses.inv(t_world_optical)
    z = terrain.height(cows.xy) + COW_CENTRE_HEIGHT
    centres = np.column_stack([cows.xy, z])
    cam = poses.apply(t_ow, centres)
    out: list[tuple[np.ndarray, float, int]] = []
    rvec, _ = cv2.Rodrigues(t_ow[:3, :3])
    for i in np.flatnonzero((cam[:, 2] > 1.0) & (cam[:, 2] < 30.0)):
        cy, sy = math.cos(cows.yaw[i]), math.sin(cows.yaw[i])
        rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        surf = centres[i] + (_SPHERE * (COW_AXES * cows.scale[i])) @ rot.T
        uv, _ = cv2.projectPoints(surf, rvec, t_ow[:3, 3], K_CAMERA, D_CAMERA)
        uv = uv.reshape(-1, 2)
        box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
        clip = np.array([max(box[0], 0), max(box[1], 0), min(box[2], IMAGE_W - 1), min(box[3], IMAGE_H - 1)])
        if clip[2] - clip[0] < 8 or clip[3] - clip[1] < 8 or _box_overlap(box, clip) < 0.4:
            continue
        out.append((clip, float(cam[i, 2]), int(i)))
    out.sort(key=lambda x: x[1])
    dets: list[tuple[np.ndarray, str, float]] = []
    kept: list[np.ndarray] = []
    for box, depth, _ in out:
        occluded = any(_box_overlap(box, k) > 0.75 for k in kept)
        kept.append(box)
        p_miss = cfg.detection_miss + 0.3 * max(0.0, (depth - 15.0) / 15.0)
        if occluded or rng.uniform() < p_miss:
            continue
        w, h = box[2] - box[0], box[3] - box[1]
        c = np.array([(box[0] + box[2]) / 2 + rng.normal(0, 0.03 * w), (box[1] + box[3]) / 2 + rng.normal(0, 0.03 * h)])
        s = np.array([w, h]) * (1 + rng.normal(0, 0.05, size=2))
        cls = "cow" if rng.uniform() > cfg.detection_confusion else str(rng.choice(["horse", "sheep"]))
        dets.append((np.concatenate([c - s / 2, c + s / 2]), cls, float(rng.uniform(0.5, 0.99))))
    for _ in range(rng.poisson(cfg.detection_fp_rate)):
        w, h = rng.uniform(30, 220), rng.uniform(30, 150)
        x0, y0 = rng.uniform(0, IMAGE_W - w), rng.uniform(IMAGE_H * 0.3, IMAGE_H - h)
        dets.append((np.array([x0, y0, x0 + w, y0 + h]), str(rng.choice(["cow", "person"])),
                     float(rng.uniform(0.3, 0.7))))
    return dets


# --- messages -----------------------------------------------------------------------------------------------------


def _pose_msg(ts: Any, t: np.ndarray) -> Any:
    q = poses.to_quat(t)
    point = make(ts, "geometry_msgs/msg/Point", x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3]))
    quat = make(ts, "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return make(ts, "geometry_msgs/msg/Pose", position=point, orientation=quat)


def _odom_msg(ts: Any, stamp: int, t: np.ndarray, vel: np.ndarray, yaw_rate: float) -> Any:
    cov = np.zeros(36)
    cov[[0, 7, 14, 21, 28, 35]] = 1e-4
    v3 = "geometry_msgs/msg/Vector3"
    twist = make(ts, "geometry_msgs/msg/Twist", linear=make(ts, v3, x=float(np.hypot(*vel)), y=0.0, z=0.0),
                 angular=make(ts, v3, x=0.0, y=0.0, z=float(yaw_rate)))
    return make(
        ts, "nav_msgs/msg/Odometry", header=header(ts, stamp, FRAMES["odom"]), child_frame_id=FRAMES["base"],
        pose=make(ts, "geometry_msgs/msg/PoseWithCovariance", pose=_pose_msg(ts, t), covariance=cov),
        twist=make(ts, "geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=cov),
    )


def _tf_static(ts: Any, stamp: int) -> Any:
    items = [(FRAMES["base"], FRAMES["lidar"], T_BASE_LIDAR), (FRAMES["base"], FRAMES["camera"], T_BASE_CAMERA),
             (FRAMES["camera"], FRAMES["optical"], T_CAMERA_OPTICAL)]
    out = []
    for parent, child, t in items:
        q = poses.to_quat(t)
        v = make(ts, "geometry_msgs/msg/Vector3", x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3]))
        tr = make(ts, "geometry_msgs/msg/Transform", translation=v,
                  rotation=make(ts, "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                w=float(q[3])))
        out.append(make(ts, "geometry_msgs/msg/TransformStamped", header=header(ts, stamp, parent),
                        child_frame_id=child, transform=tr))
    return make(ts, "tf2_msgs/msg/TFMessage", transforms=out)


def _camera_info(ts: Any, stamp: int) -> Any:
    p = np.zeros((3, 4))
    p[:, :3] = K_CAMERA
    roi = make(ts, "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return make(ts, "sensor_msgs/msg/CameraInfo", header=header(ts, stamp, FRAMES["optical"]), height=IMAGE_H,
                width=IMAGE_W, distortion_model="plumb_bob", d=D_CAMERA.copy(), k=K_CAMERA.reshape(-1).copy(),
                r=np.eye(3).reshape(-1), p=p.reshape(-1), binning_x=0, binning_y=0, roi=roi)


def _hypothesis(ts: Any, cls: str, score: float, pose: Any) -> Any:
    cov = np.zeros(36)
    return make(ts, "vision_msgs/msg/ObjectHypothesisWithPose",
                hypothesis=make(ts, "vision_msgs/msg/ObjectHypothesis", class_id=cls, score=score),
                pose=make(ts, "geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=cov))


def _detections_msg(ts: Any, stamp: int, dets: list[tuple[np.ndarray, str, float]]) -> Any:
    hdr = header(ts, stamp, FRAMES["optical"])
    ident = _pose_msg(ts, np.eye(4))
    out = []
    for k, (box, cls, score) in enumerate(dets):
        centre = make(ts, "vision_msgs/msg/Pose2D",
                      position=make(ts, "vision_msgs/msg/Point2D", x=float((box[0] + box[2]) / 2),
                                    y=float((box[1] + box[3]) / 2)), theta=0.0)
        bbox = make(ts, "vision_msgs/msg/BoundingBox2D", center=centre, size_x=float(box[2] - box[0]),
                    size_y=float(box[3] - box[1]))
        out.append(make(ts, "vision_msgs/msg/Detection2D", header=hdr, results=[_hypothesis(ts, cls, score, ident)],
                        bbox=bbox, id=str(k)))
    return make(ts, "vision_msgs/msg/Detection2DArray", header=hdr, detections=out)


def _truth_msg(ts: Any, stamp: int, objects: list[tuple[str, str, np.ndarray, float, np.ndarray]],
               returns: np.ndarray) -> Any:
    """Truth of every object: results[0] = (class, 1.0); results[1] = ("lidar_returns", number of LiDAR returns
    the object gave in this scan), so an evaluation can tell occluded objects from visible ones."""
    hdr = header(ts, stamp, FRAMES["odom"])
    out = []
    for (ident, cls, centre, yaw, axes), n_ret in zip(objects, returns, strict=True):
        pose = _pose_msg(ts, poses.se3(Rotation.from_euler("z", yaw).as_matrix(), centre))
        bbox = make(ts, "vision_msgs/msg/BoundingBox3D", center=pose,
                    size=make(ts, "geometry_msgs/msg/Vector3", x=float(2 * axes[0]), y=float(2 * axes[1]),
                              z=float(2 * axes[2])))
        results = [_hypothesis(ts, cls, 1.0, pose), _hypothesis(ts, "lidar_returns", float(n_ret), pose)]
        out.append(make(ts, "vision_msgs/msg/Detection3D", header=hdr, results=results, bbox=bbox, id=ident))
    return make(ts, "vision_msgs/msg/Detection3DArray", header=hdr, detections=out)


CLOUD_LAYOUT = [("x", 0), ("y", 4), ("z", 8), ("intensity", 16), ("ring", 20)]
"""PointCloud2 record layout written by the simulator: padded (bytes 12-15 unused) like many drivers."""
CLOUD_POINT_STEP = 24


def simulate_herd(cfg: HerdConfig, out: str | Path, fmt: str = "ros1", storage: str = "mcap",
                  response: ResponseModel | None = None) -> dict[str, Any]:
    """Run the simulation and record the bag at `out` atomically; return a summary (counts, settings)."""
    cfg.check()
    resp = response or RESPONSES[cfg.response]
    herd_ss, motion_ss, sensor_ss, path_ss = np.random.SeedSequence(cfg.seed).spawn(4)
    herd_rng = np.random.default_rng(herd_ss)
    motion_rng = np.random.default_rng(motion_ss)
    sensor_rng = np.random.default_rng(sensor_ss)
    path_rng = np.random.default_rng(path_ss)
    terrain = Terrain(herd_rng, cfg)
    statics: list[tuple[str, str, np.ndarray, float, np.ndarray]] = []
    for kind, n in (("tree", cfg.n_trees), ("trough", cfg.n_troughs)):
        axes, zc = STATIC_KINDS[kind]
        for j in range(n):
            r = herd_rng.uniform(8.0, 24.0)
            a = herd_rng.uniform(0, 2 * math.pi)
            xy = np.array([r * math.cos(a), r * math.sin(a)])
            centre = np.array([xy[0], xy[1], terrain.height(xy[None])[0] + zc])
            statics.append((f"{kind}_{j}", kind, centre, float(herd_rng.uniform(-math.pi, math.pi)), axes))
    obstacle_xy = np.array([s[2][:2] for s in statics]).reshape(-1, 2)
    herd = Herd(cfg, herd_rng, obstacle_xy)
    wps = np.asarray(cfg.waypoints, np.float64) if cfg.waypoints is not None else default_waypoints(path_rng)
    robot = Robot(wps, path_rng, cfg.robot_speed_mps)
    lidar = Lidar(cfg)
    dt = 1.0 / cfg.odom_hz
    per_scan = round(cfg.odom_hz / cfg.lidar_hz)
    per_cam = round(cfg.odom_hz / cfg.camera_hz)
    cam_offset = max(1, per_cam // 2 - 1)
    n_steps = int(round(cfg.duration_s * cfg.odom_hz))
    counts = {"scans": 0, "detections": 0, "odometry": 0}
    t_wopt_of = lambda t_wb: t_wb @ T_BASE_CAMERA @ T_CAMERA_OPTICAL  # noqa: E731
    with BagWriter(out, fmt=fmt, storage=storage) as bag:
        ts = bag.ts
        bag.write(TOPICS["tf_static"], "tf2_msgs/msg/TFMessage", T0_NS, _tf_static(ts, T0_NS), latching=True)
        prev_yaw = robot.yaw
        for i in progress(range(n_steps + 1), desc="simulate herd"):
            if i > 0:
                robot.step(dt)
                herd.step(dt, motion_rng, robot, resp, cfg.flight_zone_m, cfg.paddock_half_m)
            stamp = T0_NS + round(i * dt * 1e9)
            t_wb = _robot_pose(terrain, robot.xy, robot.yaw)
            yaw_rate = ((robot.yaw - prev_yaw + math.pi) % (2 * math.pi) - math.pi) / dt
            prev_yaw = robot.yaw
            noisy = t_wb.copy()
            noisy[:2, 3] += sensor_rng.normal(0, cfg.odom_noise_m, size=2)
            noisy[:3, :3] = Rotation.from_rotvec(sensor_rng.normal(0, cfg.odom_noise_rad, 3)).as_matrix() @ t_wb[:3, :3]
            bag.write(TOPICS["odom"], "nav_msgs/msg/Odometry", stamp, _odom_msg(ts, stamp, noisy, robot.vel, yaw_rate))
            bag.write(TOPICS["truth_robot"], "nav_msgs/msg/Odometry", stamp,
                      _odom_msg(ts, stamp, t_wb, robot.vel, yaw_rate))
            counts["odometry"] += 1
            if i > 0 and i % per_scan == 0 and i < n_steps:
                cz = terrain.height(herd.xy) + COW_CENTRE_HEIGHT
                cows = [(f"cow_{k}", "cow", np.array([herd.xy[k, 0], herd.xy[k, 1], cz[k]]), float(herd.yaw[k]),
                         COW_AXES * herd.scale[k]) for k in range(herd.n)]
                objects = cows + statics
                pts, inten, seen = lidar.scan(t_wb @ T_BASE_LIDAR, terrain, [(o[2], o[3], o[4]) for o in objects],
                                              sensor_rng)
                bag.write(TOPICS["truth_objects"], "vision_msgs/msg/Detection3DArray", stamp,
                          _truth_msg(ts, stamp, objects, seen))
                ring = np.repeat(np.arange(lidar.elev.size, dtype=np.uint16), lidar.az.size)
                msg = xyz_to_cloud(ts, header(ts, stamp, FRAMES["lidar"]),
                                   {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": inten, "ring": ring},
                                   CLOUD_LAYOUT, CLOUD_POINT_STEP, height=lidar.elev.size)
                bag.write(TOPICS["cloud"], "sensor_msgs/msg/PointCloud2", stamp, msg)
                counts["scans"] += 1
            if i % per_cam == cam_offset and i < n_steps:
                dets = camera_detections(t_wopt_of(t_wb), herd, terrain, cfg, sensor_rng)
                bag.write(TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo", stamp, _camera_info(ts, stamp))
                bag.write(TOPICS["detections"], "vision_msgs/msg/Detection2DArray", stamp,
                          _detections_msg(ts, stamp, dets))
                counts["detections"] += len(dets)
    return {"bag": str(out), "format": fmt, **counts, "config": asdict(cfg)}
