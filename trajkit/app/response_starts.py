"""`trajkit eval-response`'s worlds and starts (issue 13): the named scenarios (`SCENARIOS`: herd settings, the
planted world, the analytic world), held-out start m of one (seed HELD_OUT_SEED + m, a world run until the robot
nears the herd), the robot paths each start is re-simulated under (the robot's own plan `actual`, the built-in
families of `trajkit respond`, keep course the reference, and seeded random constant-curvature arcs), and the
one-window Batch a model observes of it (`history_batch`, as the truth tables' windows are built; `plan-loop`'s too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.planning.lattice import SPEED_RANGE, arcs
from trajkit.planning.paths import RobotState, family_path
from trajkit.sim.counterfactual import SENSE_RADIUS_M, AnalyticWorld, Start, find_start, herd_start, scenario_config
from trajkit.sim.planted import PlantedConfig, planted_config, planted_start
from trajkit.sim.scenes import make_batch
from trajkit.sim.world import HerdConfig
from trajkit.table.batch import TYPE_INDEX, Batch
from trajkit.table.schema import GRID_HZ

FAMILY_ORDER = ("keep", "actual", "left", "right", "stop", "faster", "slower")
"""Paths tried first, in this order (keep course is the reference); random arcs fill the rest."""

REFERENCE = "keep"

TURN_DEG = 45.0
"""Heading change of the `left` / `right` families over the horizon."""

HELD_OUT_SEED = 10_000
"""Start m uses seed HELD_OUT_SEED + m: never a seed of a training table made with `simulate herd-truth`."""


@dataclass(frozen=True)
class CfScenario:
    """A named world for counterfactual starts: herd settings (its robot on `routes`), the planted world
    (trajkit.sim.planted), or the analytic world (`gain`)."""

    name: str
    about: str
    herd: HerdConfig | None = None
    gain: float = 0.0
    planted: PlantedConfig | None = None
    routes: str = "waypoints"


SCENARIOS: dict[str, CfScenario] = {
    "herd": CfScenario("herd", "40 cows, the default response model", HerdConfig(n_cows=40, duration_s=120.0)),
    "herd-small": CfScenario("herd-small", "20 cows, the default response model", HerdConfig(n_cows=20,
                                                                                              duration_s=120.0)),
    "herd-none": CfScenario("herd-none", "40 cows that ignore the robot: the truth does not change with the path",
                            HerdConfig(n_cows=40, duration_s=120.0, response="none")),
    "herd-manoeuvres": CfScenario("herd-manoeuvres", "40 cows, the default response model, the robot on random "
                                  "manoeuvres", HerdConfig(n_cows=40, duration_s=120.0), routes="manoeuvres"),
    "analytic": CfScenario("analytic", "5 agents moving by 0.5 x the robot's displacement (closed form)", gain=0.5),
    "planted": CfScenario("planted", "4 agents pushed away from the robot's next position within 3 m at 1 m/s "
                          "per metre inside, the robot on random manoeuvres", planted=PlantedConfig()),
}


def scenario(name: str) -> CfScenario:
    """The scenario `name`, or a TrajkitError listing the known ones."""
    if name not in SCENARIOS:
        raise TrajkitError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def make_start(sc: CfScenario, m: int, obs_len: int, pred_len: int) -> Start:
    """Held-out start m of the scenario (seed HELD_OUT_SEED + m)."""
    seed = HELD_OUT_SEED + m
    if sc.herd is not None:
        return herd_start(scenario_config(sc.herd, seed), obs_len, pred_len, routes=sc.routes)
    if sc.planted is not None:
        return planted_start(planted_config(sc.planted, seed), obs_len, pred_len)
    rng = np.random.default_rng(seed)
    heading = rng.uniform(-math.pi, math.pi)
    vel = 1.0 * np.array([math.cos(heading), math.sin(heading)])
    world = AnalyticWorld(rng.uniform(-4, 4, (5, 2)), -vel * 3.0, vel, sc.gain)
    return find_start(world, obs_len, pred_len, seed, near_m=1e9, min_s=obs_len / GRID_HZ, max_s=60.0)


def start_paths(start: Start, n: int, pred_len: int) -> dict[str, np.ndarray]:
    """`n` robot paths [pred_len, 2] from the start's robot state: FAMILY_ORDER first, then seeded random arcs."""
    check_range("n_paths", n)
    vel = (start.robot[-1] - start.robot[-2]) * GRID_HZ
    state = RobotState(position=start.robot[-1], velocity=vel, recorded=start.actual)
    out = {name: family_path(name, state, pred_len, GRID_HZ, TURN_DEG) for name in FAMILY_ORDER[:n]}
    extra = n - len(out)
    if extra > 0:
        rng = np.random.default_rng([start.seed, 11])
        speed = max(float(np.hypot(*vel)), 0.5)
        params = np.column_stack([np.radians(rng.uniform(-60, 60, extra)),
                                  speed * rng.uniform(*SPEED_RANGE, extra)])
        for k, path in enumerate(arcs(start.robot[-1], math.atan2(vel[1], vel[0]), params, pred_len, 1 / GRID_HZ)):
            out[f"arc{k}"] = path
    return out


def history_batch(animals: np.ndarray, robot: np.ndarray, obs_len: int, pred_len: int,
                  robot_future: np.ndarray | None = None) -> Batch:
    """The one-window Batch a model observes, built as the truth tables' windows are: the animals' history
    [A, obs_len, 2] present at the steps they were within SENSE_RADIUS_M of the robot, type cow, targets by the
    table's rule; the robot's history [obs_len, 2] and its future [pred_len, 2] (held at its last position where
    not given)."""
    near = sensed(animals, robot)
    pos = np.zeros((1, len(animals), obs_len + pred_len, 2))
    mask = np.zeros((1, len(animals), obs_len + pred_len), bool)
    pos[0, :, :obs_len] = animals * near[..., None]
    mask[0, :, :obs_len] = near
    future = np.repeat(robot[-1:], pred_len, axis=0) if robot_future is None else robot_future
    types = np.full((1, len(animals)), TYPE_INDEX["cow"])
    return make_batch(pos, mask, types, np.concatenate([robot, future])[None], np.ones((1, obs_len + pred_len), bool),
                      obs_len, pred_len)


def sensed(animals: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """[N, T] whether each animal [N, T, 2] is within SENSE_RADIUS_M of the robot [T, 2] at each step: the rule by
    which the truth tables' windows observe an animal."""
    return np.hypot(*(animals - robot[None]).transpose(2, 0, 1)) <= SENSE_RADIUS_M


def observed_agents(animals: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """Indices of the animals [N, obs_len, 2] within SENSE_RADIUS_M of the robot [obs_len, 2] at any observed step:
    the agents a window of the truth table holds."""
    return np.flatnonzero(sensed(animals, robot).any(axis=1))


def start_batch(start: Start, agents: np.ndarray, obs_len: int, pred_len: int) -> Batch:
    """`history_batch` of the start's chosen animals, with the robot's actual future."""
    return history_batch(start.animals[agents], start.robot, obs_len, pred_len, start.actual)
