"""Synthetic scenes as Batch objects: crowds with a robot (benchmarks, equivalence checks) and robot-avoidance
scenes in which agents step away from an approaching robot (the response-to-robot-path test and its ablation)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from trajkit.table.batch import TYPE_INDEX, Batch, target_rule
from trajkit.table.schema import GRID_HZ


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
    return make_batch(pos * mask[..., None], mask, np.broadcast_to(type_ids, (b, n)), rp, rm, obs_len, pred_len)


def simulate_avoidance(agents: np.ndarray, robot: np.ndarray, push: float = 1.5) -> np.ndarray:
    """Agents starting at `agents` [B, N, 2] that stand still except when the robot (path `robot` [B, T, 2]) comes
    close: at each 15 Hz step they move away from the robot's next position (response_step). -> [B, N, T, 2]."""
    t_len = robot.shape[1]
    dt = 1.0 / GRID_HZ
    pos = np.zeros((*agents.shape[:2], t_len, 2))
    cur = agents.astype(np.float64).copy()
    for t in range(t_len):
        pos[:, :, t] = cur
        if t + 1 < t_len:
            cur = cur + response_step(cur, robot[:, t + 1], push) * dt
    return pos


def crossing_paths(b: int, t_len: int, rng: np.random.Generator, speed: float = 1.5, lead: int = 12) -> np.ndarray:
    """Straight robot paths [b, t_len, 2] in random directions that pass a random point near the origin `lead`
    steps after the start."""
    aim = rng.uniform(-1.5, 1.5, (b, 2))
    angle = rng.uniform(-np.pi, np.pi, b)
    u = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    k = np.arange(t_len)[None, :, None] - lead
    return aim[:, None] + u[:, None] * speed * k / GRID_HZ


def avoidance_tracks(n_passes: int, n_agents: int = 3, pass_s: float = 4.0, seed: int = 0, push: float = 1.5,
                     dataset: str = "avoid") -> pd.DataFrame:
    """World-frame tracks (the input of stages.build_table) of `n_passes` robot passes through groups of
    pedestrians that step away from it; each pass has new agents and is followed by 1 s without rows, so no
    window spans two passes."""
    rng = np.random.default_rng(seed)
    steps = int(round(pass_s * GRID_HZ))
    agents = rng.uniform(-2.0, 2.0, (n_passes, n_agents, 2))
    robot = crossing_paths(n_passes, steps, rng, lead=steps // 2)
    pos = simulate_avoidance(agents, robot, push)
    t = np.arange(steps) / GRID_HZ
    parts = []
    for p in range(n_passes):
        t0 = p * (pass_s + 1.0)
        for a in range(n_agents):
            parts.append(pd.DataFrame({"dataset": dataset, "scene": "passes", "agent_id": p * (n_agents + 1) + a,
                                       "agent_type": "pedestrian", "controlled": False, "t": t0 + t,
                                       "x": pos[p, a, :, 0], "y": pos[p, a, :, 1]}))
        parts.append(pd.DataFrame({"dataset": dataset, "scene": "passes", "agent_id": p * (n_agents + 1) + n_agents,
                                   "agent_type": "robot", "controlled": True, "t": t0 + t,
                                   "x": robot[p, :, 0], "y": robot[p, :, 1]}))
    return pd.concat(parts, ignore_index=True)


def response_step(agents: np.ndarray, robot_next: np.ndarray, push: float = 1.5) -> np.ndarray:
    """Velocity [B, N, 2] (m/s) of agents at `agents` [B, N, 2] stepping away from the robot's next position [B, 2]:
    speed push * exp(-d / 1.5 m) at distance d."""
    away = agents - robot_next[:, None]
    d = np.linalg.norm(away, axis=-1, keepdims=True).clip(1e-6)
    return push * np.exp(-d / 1.5) * away / d


def make_batch(pos: np.ndarray, mask: np.ndarray, types: np.ndarray, robot_pos: np.ndarray, robot_mask: np.ndarray,
           obs_len: int, pred_len: int) -> Batch:
    """A Batch from numpy arrays: pos [B, N, T, 2] metres, mask [B, N, T], types [B, N] (TYPE_INDEX), robot path and
    mask; targets by the paper's rule (present at the last observed step and in >= 50% of the observed steps)."""
    m = torch.from_numpy(np.ascontiguousarray(mask))
    obs = m[:, :, :obs_len]
    target = target_rule(obs.sum(dim=-1), obs[:, :, -1], obs.shape[-1])
    return Batch(pos=torch.from_numpy(np.ascontiguousarray(pos)).float(), mask=m,
                 types=torch.from_numpy(np.array(types)).long(), target=target,
                 robot_pos=torch.from_numpy(np.ascontiguousarray(robot_pos)).float(),
                 robot_mask=torch.from_numpy(np.ascontiguousarray(robot_mask)), obs_len=obs_len, pred_len=pred_len)
