"""`trajkit simulate herd-truth` and `simulate planted-truth`: the simulator's ground truth as canonical tables,
the training data of the models `trajkit eval-response` judges; their seeds stay below the held-out starts'
(`response_starts.HELD_OUT_SEED`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pandas as pd

from trajkit.app.response_starts import HELD_OUT_SEED, SCENARIOS
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, publish_files
from trajkit.core.progress import progress
from trajkit.core.ranges import check_range
from trajkit.sim.counterfactual import SENSE_RADIUS_M, scenario_config, truth_tracks, world_tracks
from trajkit.sim.planted import PlantedConfig, PlantedWorld, planted_config
from trajkit.sim.routes import check_routes
from trajkit.sim.world import HerdConfig
from trajkit.table.schema import write_table
from trajkit.table.stages import StageSettings, build_table


def check_training_seeds(seeds: int, first_seed: int) -> None:
    """Refuse a seed range a truth table cannot have: none, negative, or reaching the held-out starts' seeds."""
    check_range("seeds", seeds)
    check_range("first_seed", first_seed)
    if first_seed + seeds > HELD_OUT_SEED:
        raise TrajkitError(f"training seeds must stay below {HELD_OUT_SEED} (the held-out starts' seeds)")


def publish_truth(out: Path, frames: list[pd.DataFrame], meta: dict[str, Any], name: str) -> Path:
    """The tracks `frames` through the shared table stages (folds by time within each scene), published as
    OUT/`name` with `meta` in the table's metadata."""
    table = build_table(pd.concat(frames, ignore_index=True), StageSettings(), {**meta,
                                                                               "sense_radius_m": SENSE_RADIUS_M})

    def build(stage: Path) -> None:
        write_table(table, stage / name)

    publish_files(out, [Path(name)], build)
    return out / name


def write_truth_table(out: str | Path, n_cows: int, seeds: int, duration_s: float, first_seed: int = 0,
                      response: str | None = None, routes: str = "waypoints") -> Path:
    """`trajkit simulate herd-truth`: the simulator's ground truth of `seeds` worlds (seeds first_seed.., each a
    scene with its own random robot route: a waypoint loop or, `routes` = "manoeuvres", random stops, turns and
    speed changes) as one canonical table, OUT/herd_truth.parquet (folds by time within each scene), the training
    data of the models `eval-response` judges."""
    check_training_seeds(seeds, first_seed)
    check_routes(routes)
    out = check_writable(out)
    base = HerdConfig(n_cows=n_cows, duration_s=duration_s)
    if response is not None:
        base = replace(base, response=response)
    frames = [truth_tracks(scenario_config(base, s), routes=routes)
              for s in progress(range(first_seed, first_seed + seeds), desc="simulate herd truth")]
    meta = {"source": "trajkit simulate herd-truth", "cows": n_cows, "seeds": seeds, "first_seed": first_seed,
            "duration_s": duration_s, "response": base.response}
    if routes != "waypoints":  # the waypoint tables' metadata stay as they were
        meta["routes"] = routes
    return publish_truth(out, frames, meta, "herd_truth.parquet")


def write_planted_table(out: str | Path, seeds: int, duration_s: float, first_seed: int = 0,
                        base: PlantedConfig | None = None) -> Path:
    """`trajkit simulate planted-truth`: the ground truth of `seeds` planted worlds (trajkit.sim.planted; seeds
    first_seed.., each a scene) as one canonical table, OUT/planted_truth.parquet: the training data of the models
    `eval-response --scenario planted` judges."""
    check_training_seeds(seeds, first_seed)
    base = replace(base or SCENARIOS["planted"].planted or PlantedConfig(), duration_s=duration_s)
    base.check()
    out = check_writable(out)
    frames = [world_tracks(PlantedWorld(planted_config(base, s)), duration_s, "planted_truth", f"seed{s}")
              for s in progress(range(first_seed, first_seed + seeds), desc="simulate planted truth")]
    meta = {"source": "trajkit simulate planted-truth", "agents": base.n_agents, "seeds": seeds,
            "first_seed": first_seed, "duration_s": duration_s, "radius_m": base.radius_m, "gain": base.gain}
    return publish_truth(out, frames, meta, "planted_truth.parquet")
