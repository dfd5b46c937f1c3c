"""The simulated spinning LiDAR: rays cast against the terrain, every ellipsoid and the robot's own body, with range
noise and dropouts, so the perception pipeline sees what a Velodyne on this robot would."""

from __future__ import annotations

import math

import numpy as np

from trajkit.robot import poses
from trajkit.sim.world import BODY_MAX, BODY_MIN, T_BASE_LIDAR, HerdConfig, Terrain


class Lidar:
    """A spinning multi-beam LiDAR ray-cast against the terrain, ellipsoids and the robot's own body."""

    def __init__(self, cfg: HerdConfig) -> None:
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
