"""Synthetic scenes as Batch objects: crowds with a robot (benchmarks, equivalence checks) and robot-avoidance
scenes in which agents step away from an approaching robot (the response-to-robot-path test and its ablation)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from trajkit.batch import TYPE_INDEX, Batch
from trajkit.schema import GRID_HZ


def crowd_batch(b: int, n: int, obs_len: int, pred_len: int, types: Sequence[str] = ("pedestrian",),
                robot: bool = True, gaps: bool = False, extent: float = 10.0, seed: int = 0) -> Batch:
    """B windows of n agents walking at 0.5-2 m/s with gentle turns inside an `extent`-metre square, types drawn
    in turn from `types`, and a robot crossing the scene; with `gaps`, agents enter/leave at random steps."""
    rng = np.random.default_rng(seed)
    t_len = obs_len + pred_len
    dt = 1.0 / GRID_HZ
    start = rng.uniform(-extent / 2, extent / 2, (b, n, 1, 2))
    speed = rng.uniform(0.5, 2.0, (b, n, 1))
    heading = rng.uniform(-np.pi, np.pi, (b, n, 1)) + np.cumsum(rng.normal(0, 0.05, (b, n, t_len)), axis=-1)
    vel = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    pos = start + np.cumsum(vel * dt, axis=2) - vel[:, :, :1] * dt
    mask = np.ones((b, n, t_len), bool)
    if gaps:
        enter = rng.integers(0, obs_len - 1, (b, n))
        leave = rng.integers(obs_len, t_len + 1, (b, n))
        steps = np.arange(t_len)
        mask = (steps >= enter[..., None]) & (steps < leave[..., None])
        mask[:, 0, :] = True
    type_ids = np.array([TYPE_INDEX[types[i % len(types)]] for i in range(n)])
    rp = np.zeros((b, t_len, 2))
    rm = np.zeros((b, t_len), bool)
    if robot:
        r0 = rng.uniform(-extent / 2, extent / 2, (b, 1, 2))
        rv = rng.normal(0, 1, (b, 1, 2))
        rv = rv / np.linalg.norm(rv, axis=-1, keepdims=True)
        rp = r0 + rv * np.arange(t_len)[None, :, None] * dt
        rm[:] = True
    return _batch(pos * mask[..., None], mask, np.broadcast_to(type_ids, (b, n)), rp, rm, obs_len, pred_len)


def avoidance_batch(b: int, n: int, obs_len: int, pred_len: int, seed: int = 0, push: float = 1.5,
                    robot_speed: float = 1.5) -> Batch:
    """Agents that stand still except when a robot comes close: each step they move away from the robot's next
    position, faster the closer it is (speed push * exp(-d / 1.5 m), m/s). The robot drives straight through the
    scene towards a random point near the agents, so the response depends on the robot's planned path."""
    rng = np.random.default_rng(seed)
    t_len = obs_len + pred_len
    dt = 1.0 / GRID_HZ
    agents = rng.uniform(-2.0, 2.0, (b, n, 2))
    aim = rng.uniform(-1.5, 1.5, (b, 2))
    angle = rng.uniform(-np.pi, np.pi, b)
    u = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    robot = aim[:, None] - u[:, None] * robot_speed * dt * (obs_len + 2) + u[:, None] * robot_speed * dt * np.arange(
        t_len)[None, :, None]
    pos = np.zeros((b, n, t_len, 2))
    cur = agents.copy()
    for t in range(t_len):
        pos[:, :, t] = cur
        if t + 1 < t_len:
            cur = cur + response_step(cur, robot[:, t + 1], push) * dt
    mask = np.ones((b, n, t_len), bool)
    types = np.full((b, n), TYPE_INDEX["pedestrian"])
    return _batch(pos, mask, types, robot, np.ones((b, t_len), bool), obs_len, pred_len)


def response_step(agents: np.ndarray, robot_next: np.ndarray, push: float = 1.5) -> np.ndarray:
    """Velocity [B, N, 2] (m/s) of agents at `agents` [B, N, 2] stepping away from the robot's next position [B, 2]."""
    away = agents - robot_next[:, None]
    d = np.linalg.norm(away, axis=-1, keepdims=True).clip(1e-6)
    return push * np.exp(-d / 1.5) * away / d


def straight_path(start: torch.Tensor, velocity: torch.Tensor, steps: int) -> torch.Tensor:
    """A straight planned path [B, steps, 2] from `start` [B, 2] at `velocity` [B, 2] m/s, sampled at 15 Hz."""
    k = torch.arange(1, steps + 1, dtype=start.dtype, device=start.device)[None, :, None]
    return start[:, None] + velocity[:, None] * k / GRID_HZ


def _batch(pos: np.ndarray, mask: np.ndarray, types: np.ndarray, robot_pos: np.ndarray, robot_mask: np.ndarray,
           obs_len: int, pred_len: int) -> Batch:
    """A Batch from numpy arrays (targets by the paper's rule)."""
    m = torch.from_numpy(np.ascontiguousarray(mask))
    obs = m[:, :, :obs_len]
    target = obs[:, :, -1] & (obs.float().mean(dim=-1) >= 0.5)
    return Batch(pos=torch.from_numpy(np.ascontiguousarray(pos)).float(), mask=m,
                 types=torch.from_numpy(np.array(types)).long(), target=target,
                 robot_pos=torch.from_numpy(np.ascontiguousarray(robot_pos)).float(),
                 robot_mask=torch.from_numpy(np.ascontiguousarray(robot_mask)), obs_len=obs_len, pred_len=pred_len)
