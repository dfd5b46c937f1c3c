"""Small synthetic canonical tables for the zoo tests, built through the shared stages (stages.build_table)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from trajkit.table.schema import TrackTable
from trajkit.table.stages import StageSettings, build_table


def synthetic_tracks(
    n_scenes: int = 1,
    n_agents: int = 6,
    duration_s: float = 40.0,
    seed: int = 0,
    robot: bool = False,
    dataset: str = "synth",
    hz: float = 15.0,
) -> pd.DataFrame:
    """World-frame tracks of agents on smooth curved paths (constant speed and turn rate per agent, small noise)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / hz)
    parts = []
    types = ["pedestrian", "biker", "skater"]
    for s in range(n_scenes):
        for a in range(n_agents):
            speed = rng.uniform(0.8, 2.0)
            omega = rng.uniform(-0.15, 0.15)
            theta0 = rng.uniform(-np.pi, np.pi)
            x0, y0 = rng.uniform(-10, 10, size=2)
            th = theta0 + omega * t
            if abs(omega) > 1e-9:
                x = x0 + speed / omega * (np.sin(th) - np.sin(theta0))
                y = y0 - speed / omega * (np.cos(th) - np.cos(theta0))
            else:
                x = x0 + speed * t * np.cos(theta0)
                y = y0 + speed * t * np.sin(theta0)
            x = x + rng.normal(0, 0.01, len(t))
            y = y + rng.normal(0, 0.01, len(t))
            parts.append(pd.DataFrame({
                "dataset": dataset, "scene": f"scene{s}", "agent_id": a, "agent_type": types[a % len(types)],
                "controlled": False, "t": t, "x": x, "y": y,
            }))
        if robot:
            parts.append(pd.DataFrame({
                "dataset": dataset, "scene": f"scene{s}", "agent_id": 1000, "agent_type": "robot",
                "controlled": True, "t": t, "x": 0.5 * t - 10.0, "y": np.zeros_like(t),
            }))
    return pd.concat(parts, ignore_index=True)


def synthetic_table(grid_hz: float = 15.0, **kw) -> TrackTable:
    """A canonical TrackTable from `synthetic_tracks(**kw)`, via the shared stages, on a `grid_hz` grid."""
    return build_table(synthetic_tracks(**kw), StageSettings(hz=grid_hz), {"source": "tests/helpers_tables.py"})
