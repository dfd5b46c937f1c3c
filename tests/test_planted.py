"""The planted response (issue 22, item 4) and the robot's random manoeuvres (items 4 and 5): the planted world moves
its agents by the documented closed form of the robot's next position, two robot paths differ only by the push,
the manoeuvring robot stops, turns and changes speed at random times, the truth tables are written by their
commands, and a small RRNN-Vel trained for seconds on a robot with an unsteady drive responds to the robot where
its no-robot ablation cannot."""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import torch
from click.testing import CliRunner

from trajkit.app.response_eval import evaluate_starts
from trajkit.app.response_starts import SCENARIOS, make_start, start_paths
from trajkit.cli import main
from trajkit.sim.behaviour import linear_push
from trajkit.sim.counterfactual import branch, follow, truth_tracks
from trajkit.sim.planted import PlantedConfig, PlantedWorld
from trajkit.sim.routes import ManoeuvreRobot, ManoeuvreSettings
from trajkit.sim.world import HerdConfig
from trajkit.table.batch import Prediction
from trajkit.table.schema import GRID_HZ

OBS, PRED = 8, 12


class PlantOracle:
    """Predicts the plant itself: each agent still (no drift, no pull home) but pushed away from each planned
    position by the closed form."""

    def __init__(self, cfg: PlantedConfig) -> None:
        self.cfg = cfg

    def predict(self, batch, robot_future=None) -> Prediction:
        x = batch.pos[:, :, batch.obs_len - 1].double().numpy()  # [B, N, 2]
        fut = robot_future.double().numpy()  # [B, P, 2]
        out = np.zeros((*x.shape[:2], fut.shape[1], 2))
        for b in range(len(x)):
            xb = x[b].copy()
            for k in range(fut.shape[1]):
                xb = xb + linear_push(xb, fut[b, k], self.cfg.radius_m, self.cfg.gain) / GRID_HZ
                out[b, :, k] = xb
        mu = torch.from_numpy(out).float()
        return Prediction(params=torch.cat([mu, torch.full_like(mu, 0.1), torch.zeros_like(mu[..., :1])], dim=-1))


def test_linear_push_is_gain_times_depth_inside_the_radius_and_away_from_the_robot():
    xy = np.array([[1.0, 0.0], [0.0, -2.5], [4.0, 0.0], [0.0, 0.0]])
    v = linear_push(xy, np.zeros(2), radius_m=3.0, gain=0.5)
    np.testing.assert_allclose(v, [[1.0, 0.0], [0.0, -0.25], [0.0, 0.0], [1.5, 0.0]])


def test_planted_step_is_the_closed_form_of_the_robots_next_position():
    """Without drift or pull home, x^{t+1} = x^t + push(x^t, R^{t+1}) / 15 exactly, whatever the robot does between
    grid points."""
    world = PlantedWorld(PlantedConfig(n_agents=3, seed=3, drift_mps=0.0, home_rate=0.0))
    world.xy = np.array([[0.5, 0.2], [2.0, -1.0], [6.0, 6.0]])
    path = np.column_stack([np.linspace(-1.0, 1.5, 10), np.full(10, 0.1)])
    before = world.animals()
    for target, after in follow(world, np.array([-1.2, 0.0]), path):
        np.testing.assert_allclose(after, before + linear_push(before, target, 3.0, 1.0) / GRID_HZ, atol=1e-12)
        before = after


def test_paths_change_the_planted_future_only_through_the_push():
    start = make_start(SCENARIOS["planted"], 0, OBS, PRED)
    far = start.robot[-1] + np.array([500.0, 0.0])
    paths = np.stack([np.repeat(far[None], PRED, 0), np.repeat(far[None] + 1.0, PRED, 0),
                      *start_paths(start, 4, PRED).values()])
    truth = branch(start, paths)
    np.testing.assert_array_equal(truth[0], truth[1])  # out of reach: the same noise, the same future
    assert np.abs(truth[2:] - truth[0]).max() > 0.02  # the paths near the agents push them (centimetres)
    np.testing.assert_array_equal(branch(start, paths), truth)  # seeded, and branching leaves the start as it was


def test_manoeuvre_robot_stops_turns_and_changes_speed_at_random_times_inside_its_area():
    settings = ManoeuvreSettings(area_m=6.0)
    a = ManoeuvreRobot(np.random.default_rng(4), settings)
    b = copy.deepcopy(a)
    xy, speed, yaw = [], [], []
    for _ in range(60 * 120):
        a.step(1 / 60)
        xy.append(a.xy), speed.append(a.speed), yaw.append(a.yaw)
    b_xy = [b.step(1 / 60) or b.xy for _ in range(60 * 120)]
    np.testing.assert_array_equal(np.array(xy), np.array(b_xy))  # seeded
    speed, yaw = np.array(speed), np.unwrap(np.array(yaw))
    assert (speed < 1e-9).mean() > 0.05 and speed.max() > 1.0  # it stops, and it drives
    assert np.ptp(yaw) > np.pi and np.hypot(*np.array(xy).T).max() < settings.area_m + 3.0
    other = ManoeuvreRobot(np.random.default_rng(5), settings)
    other.step(1 / 60)
    assert not np.allclose(other.xy, xy[0])  # another seed, another route


def test_herd_truth_with_manoeuvre_routes(tmp_path):
    df = truth_tracks(HerdConfig(n_cows=8, duration_s=30.0, seed=2), routes="manoeuvres")
    robot = df[df.controlled][["x", "y"]].to_numpy()
    speed = np.hypot(*np.diff(robot, axis=0).T) * GRID_HZ
    assert (speed < 0.05).any() and speed.max() > 0.5
    assert not np.allclose(robot, truth_tracks(HerdConfig(n_cows=8, duration_s=30.0, seed=2))[lambda d: d.controlled]
                           [["x", "y"]].to_numpy())
    out = tmp_path / "t"
    r = CliRunner().invoke(main, ["simulate", "herd-truth", "--out", str(out), "--cows", "6", "--seeds", "1",
                                  "--duration", "10", "--routes", "manoeuvres"])
    assert r.exit_code == 0, r.output
    assert (out / "herd_truth.parquet").exists()
    r = CliRunner().invoke(main, ["simulate", "herd-truth", "--out", str(tmp_path / "u"), "--routes", "zigzag"])
    assert r.exit_code == 2 and "--routes" in r.output and "Traceback" not in r.output
    start = make_start(SCENARIOS["herd-manoeuvres"], 0, OBS, PRED)  # eval-response's herd with manoeuvres
    assert start.robot.shape == (OBS, 2) and not np.allclose(start.robot, make_start(SCENARIOS["herd"], 0, OBS,
                                                                                        PRED).robot)


def test_planted_truth_command_writes_a_seeded_table_and_refuses_held_out_seeds(tmp_path):
    args = ["simulate", "planted-truth", "--seeds", "2", "--duration", "10"]
    for name in ("a", "b"):
        r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / name)])
        assert r.exit_code == 0, r.output
    a, b = (tmp_path / n / "planted_truth.parquet" for n in ("a", "b"))
    assert a.read_bytes() == b.read_bytes()
    df = pd.read_parquet(a)
    assert set(df.agent_type) == {"cow", "robot"} and df.scene.nunique() == 2
    r = CliRunner().invoke(main, ["simulate", "planted-truth", "--out", str(tmp_path / "c"), "--first-seed", "9999",
                                  "--seeds", "2"])
    assert r.exit_code == 2 and "below 10000" in r.output and not (tmp_path / "c").exists()


def test_oracle_ranks_the_planted_paths():
    """The plant's own closed form (no drift) ranks the paths almost perfectly: the scenario's ranking is
    well-posed."""
    rows, _, _ = evaluate_starts({"oracle": PlantOracle(SCENARIOS["planted"].planted)}, SCENARIOS["planted"],
                                 n_paths=8, n_starts=4, obs_len=OBS, pred_len=PRED)
    (row,) = rows
    assert row["spearman"] > 0.95 and 0.9 < row["pred_disturbance"] / row["true_disturbance"] < 1.1


TINY_MODEL = {"embed": 32, "edge_hidden": 64, "node_hidden": 32, "att_dim": 32}
TINY_TRAIN = {"lr": 0.01, "patience": 0, "max_val_windows": 64, "max_rollout_windows": 16}
TINY_JITTER = 1.0
"""The tiny version's robot drives with an unsteady drive of 1 m per square-root second (about 26 cm a grid step,
against the bench's 5 cm): its next position is nearly independent of its past, so the push is the dominant signal
in every training window and a small RRNN-Vel (embeddings 32, edge LSTM 64, node LSTM 32) learns it in about 1,000
Adam steps (lr 0.01, 20 epochs of 800 windows, batch 16: about 35 s on 2 cores). At the bench's jitter the same
budget learns nothing (docs/counterfactual.md, "Planted response"). Response errors against the ablation's on
training seeds 0-4: 0.29, 0.52, 0.39, 0.39, 0.46."""


def test_tiny_training_learns_the_plant_where_the_ablation_cannot(tmp_path):
    """On a tiny planted table, RRNN-Vel's counterfactual response error (the error in the change each robot path
    causes, scored by eval-response against the simulator on the held-out planted scenario, at the bench's jitter)
    is clearly below its no-robot ablation's, which cannot predict any change."""
    from dataclasses import replace

    from trajkit.app import train_named
    from trajkit.app.response_eval import run_eval_response
    from trajkit.app.truth_tables import write_planted_table
    from trajkit.core.config import toml_text
    from trajkit.models import registry

    base = SCENARIOS["planted"].planted
    base = replace(base, route=replace(base.route, jitter=TINY_JITTER))
    table = write_planted_table(tmp_path / "table", seeds=8, duration_s=60.0, base=base).parent
    for name, epochs in (("rrnn_vel", 20), ("rrnn_vel_norobot", 1)):  # the ablation's response is 0 at any budget
        sections = {k: dict(v) for k, v in registry.load_config(name).items() if k in ("model", "train")}
        sections["model"].update(TINY_MODEL)
        sections["train"].update(TINY_TRAIN)
        config = tmp_path / f"{name}.toml"
        config.write_text(toml_text(sections))
        train_named(name, table, 4, 8, tmp_path / name, config_path=config, seed=0, epochs=epochs,
                    max_train_windows=800, batch_size=16)
    rep = run_eval_response([str(tmp_path / "rrnn_vel"), str(tmp_path / "rrnn_vel_norobot")], "planted", 5, 3,
                            tmp_path / "eval")
    rows = {r["model"]: r for r in rep["models"]}
    fed, blind = rows["rrnn_vel"], rows["rrnn_vel_norobot"]
    assert blind["pred_disturbance"] == 0.0  # the ablation cannot respond at all
    assert blind["response_error"] > 0.02  # the paths do move the agents (centimetres)
    assert fed["response_error"] < 0.7 * blind["response_error"]
    assert fed["pred_disturbance"] > 0.3 * fed["true_disturbance"]
