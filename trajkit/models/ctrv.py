"""CTRV: constant turn rate and velocity, in closed form, with horizon-dependent sigmas fitted on training residuals.

Speed and turn rate are weighted averages (weights rising linearly towards the present) over the most recent
`window` displacements (8 steps = 0.53 s at 15 Hz). Each displacement is a chord of the arc: its heading is the
tangent at the chord's mid-time, and chord speed underestimates arc speed by sin(w dt/2)/(w dt/2); both are
corrected, so exact circular motion is reproduced exactly. Zero turn rate falls back to a straight line.
Numpy on the CPU: no network, no gradient; `fit` only measures residual sigmas (per step, per axis, and rho).
Deterministic (`generative = False`), as the paper's CTRV ("a weighted average of the most recent 8 timesteps"): it
is scored on its one forecast; the sigmas give its NLL only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from trajkit.models import registry
from trajkit.models.arcs import ctrv_arc
from trajkit.models.base import (
    TrajectoryModel,
    check_config,
    horizon_of,
    point_samples,
    read_horizon,
    read_model_meta,
    write_model_meta,
)
from trajkit.table.batch import Batch, Prediction, require_finite
from trajkit.table.schema import GRID_HZ

MIN_SIGMA = 0.01


def ctrv_rollout(pos: np.ndarray, mask: np.ndarray, pred_len: int, window: int = 8, hz: float = GRID_HZ,
                 min_speed: float = 0.05) -> np.ndarray:
    """Mean CTRV forecast [M, pred_len, 2] from observed tracks pos [M, obs, 2] (metres), mask [M, obs]."""
    m, obs = mask.shape
    dt = 1.0 / hz
    k = min(window, obs - 1)
    p = pos[:, obs - k - 1 :].astype(np.float64)
    pm = mask[:, obs - k - 1 :]
    d = p[:, 1:] - p[:, :-1]  # [M, k, 2] displacement j ends at step obs-k+j
    dv = pm[:, 1:] & pm[:, :-1]
    w = np.arange(1, k + 1, dtype=np.float64)[None, :] * dv
    wsum = w.sum(axis=1)
    chord = np.hypot(d[..., 0], d[..., 1]) * hz
    heading = np.arctan2(d[..., 1], d[..., 0])
    # turn rate from consecutive chord headings
    dh = np.angle(np.exp(1j * (heading[:, 1:] - heading[:, :-1]))) * hz
    moving = chord > min_speed
    tv = dv[:, 1:] & dv[:, :-1] & moving[:, 1:] & moving[:, :-1]
    tw = w[:, 1:] * tv
    tws = tw.sum(axis=1)
    omega = np.where(tws > 0, (tw * dh).sum(axis=1) / np.where(tws > 0, tws, 1.0), 0.0)
    speed = np.where(wsum > 0, (w * chord).sum(axis=1) / np.where(wsum > 0, wsum, 1.0), 0.0)
    half = 0.5 * omega * dt
    corr = np.where(np.abs(half) > 1e-9, half / np.where(np.abs(half) > 1e-9, np.sin(half), 1.0), 1.0)
    speed = np.where(speed > min_speed, speed * corr, 0.0)
    # heading at the last observed step: each chord heading carried forward from its mid-time by the turn rate
    lag = (k - np.arange(1, k + 1) + 0.5)[None, :] * dt
    ang = heading + omega[:, None] * lag
    hw = w * moving
    theta = np.arctan2((hw * np.sin(ang)).sum(axis=1), (hw * np.cos(ang)).sum(axis=1))
    # last present observed position
    idx = np.where(mask, np.arange(obs)[None, :], -1).max(axis=1)
    last = pos[np.arange(m), np.clip(idx, 0, None)].astype(np.float64)
    tk = np.arange(1, pred_len + 1, dtype=np.float64) * dt
    return ctrv_arc(last, theta, omega, speed, tk, straight_below=1e-6)


@registry.register("ctrv")
class CTRV(TrajectoryModel):
    """Constant turn rate and velocity; sigmas per horizon step fitted on training residuals."""

    display_name = "CTRV"
    generative = False  # one closed-form forecast per agent
    unfitted = ("loaded by name without a fit: its sigmas are the defaults (0.1 m per predicted step, growing "
                "linearly), so its NLL is not a fitted one; its ADE/FDE do not depend on them")
    default_config: ClassVar[dict[str, Any]] = {"window": 8, "min_speed": 0.05, "fit_windows": 5000}

    def __init__(self, config: dict[str, Any] | None = None):
        super().__init__(check_config("ctrv", self.default_config, config))
        self.sigma = np.zeros((0, 2))
        self.rho = np.zeros(0)
        self.stats: dict[str, list[float]] = {"mean": [0.0, 0.0], "std": [1.0, 1.0]}
        self.horizon: dict[str, Any] = {}
        self.data_hash = ""

    def _mean(self, batch: Batch) -> tuple[np.ndarray, np.ndarray]:
        """Mean forecasts [B, N, P, 2] and which agents had an observed step [B, N]."""
        obs = batch.obs_len
        pos = batch.pos[:, :, :obs].cpu().numpy()
        mask = batch.mask[:, :, :obs].cpu().numpy()
        b, n = mask.shape[:2]
        present = mask.any(axis=-1)
        out = np.zeros((b, n, batch.pred_len, 2))
        if present.any():
            out[present] = ctrv_rollout(pos[present], mask[present], batch.pred_len, int(self.config["window"]),
                                        hz=batch.hz, min_speed=float(self.config["min_speed"]))
        return out, present

    def fit(self, train: Any, val: Any, config: Any = None) -> list[dict[str, Any]]:
        """Measure per-step residual sigmas and rho of the mean forecast on (up to fit_windows) training windows."""
        self.stats = train.stats
        self.horizon = horizon_of(train)
        self.data_hash = train.data_hash
        sub = train.limit(int(self.config["fit_windows"]), seed=0)
        p = train.spec.pred_len
        s2, sxy, cnt = np.zeros((p, 2)), np.zeros(p), np.zeros(p)
        for batch in sub.batches(512):
            mean, _ = self._mean(batch)
            obs = batch.obs_len
            sel = (batch.target[..., None] & batch.mask[:, :, obs:]).cpu().numpy()  # [B, N, P]
            r = batch.pos[:, :, obs:].cpu().numpy() - mean
            s2 += (r**2 * sel[..., None]).sum(axis=(0, 1))
            sxy += (r[..., 0] * r[..., 1] * sel).sum(axis=(0, 1))
            cnt += sel.sum(axis=(0, 1))
        c = np.maximum(cnt, 1)
        self.sigma = np.maximum(np.sqrt(s2 / c[:, None]), MIN_SIGMA)
        self.rho = np.clip(sxy / c / (self.sigma[:, 0] * self.sigma[:, 1]), -0.95, 0.95)
        return [{"epoch": 0, "residual_windows": len(sub), "sigma_last_step": self.sigma[-1].tolist()}]

    def _sigmas(self, pred_len: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-step sigmas [P, 2] and rho [P]; steps beyond the fitted horizon grow linearly from the last one."""
        fitted = len(self.sigma)
        steps = np.arange(1, pred_len + 1)
        if fitted == 0:
            return np.stack([0.1 * steps, 0.1 * steps], axis=1).astype(np.float64), np.zeros(pred_len)
        if pred_len <= fitted:
            return self.sigma[:pred_len], self.rho[:pred_len]
        extra = self.sigma[-1][None, :] * (steps[fitted:, None] / fitted)
        return np.concatenate([self.sigma, extra]), np.concatenate([self.rho, np.full(pred_len - fitted, self.rho[-1])])

    def predict(self, batch: Batch, robot_future: torch.Tensor | None = None) -> Prediction:
        """Closed-form CTRV means with fitted sigmas, in metres (CTRV ignores the robot's plan)."""
        batch = require_finite(batch, robot_future)
        mean, _ = self._mean(batch)
        sig, rho = self._sigmas(batch.pred_len)
        b, n, p = mean.shape[:3]
        params = np.empty((b, n, p, 5), np.float32)
        params[..., :2] = mean
        params[..., 2:4] = sig[None, None]
        params[..., 4] = rho[None, None]
        return Prediction(params=torch.from_numpy(params).to(batch.pos.device))

    def sample(self, batch: Batch, k: int, robot_future: torch.Tensor | None = None, seed: int = 0) -> torch.Tensor:
        """k identical copies of the one forecast (deterministic: `seed` changes nothing)."""
        return point_samples(self.predict(batch, robot_future), k)

    def save(self, directory: str | Path) -> Path:
        """Write model.json: config, horizon, statistics, and the fitted sigmas/rho."""
        write_model_meta(directory, {"name": self.name, "config": self.config, "horizon": self.horizon,
                                     "stats": self.stats, "data_hash": self.data_hash,
                                     "extra": {"sigma": self.sigma.tolist(), "rho": self.rho.tolist()}})
        return Path(directory)

    @classmethod
    def load(cls, directory: str | Path) -> CTRV:
        """Read a CTRV written by `save`."""
        meta = read_model_meta(directory, expect_name=cls.name)
        m = cls(meta.get("config"))
        m.horizon = read_horizon(meta.get("horizon", {}))
        m.stats = meta["stats"]
        m.data_hash = meta.get("data_hash", "")
        m.sigma = np.asarray(meta["extra"]["sigma"], np.float64).reshape(-1, 2)
        m.rho = np.asarray(meta["extra"]["rho"], np.float64)
        return m
