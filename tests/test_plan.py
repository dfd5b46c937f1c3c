"""`trajkit plan`: the lattice's geometry, one batched predict per plan, the cost picks the goal's direction and
avoids an agent standing on the way, and the command writes plan.png/plan.json (a bad goal: exit 2, nothing)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_tracks

from trajkit.app import plan as plan_mod
from trajkit.cli import main
from trajkit.models import registry
from trajkit.planning.lattice import lattice, lattice_paths
from trajkit.planning.scoring import CostWeights, score_paths
from trajkit.sim.scenes import make_batch
from trajkit.table.schema import write_table
from trajkit.table.stages import StageSettings, build_table
from trajkit.table.windows import WindowSpec, build_windows, split_windows

OBS, PRED, HZ = 12, 8, 15.0


def test_lattice_geometry():
    p0, v0 = np.array([1.0, 2.0]), np.array([0.0, 1.0])  # heading +y at 1 m/s
    paths = lattice_paths(p0, v0, PRED, 1 / HZ, turn_rates=3, speeds=2)
    params = lattice(3, 2, 60.0, 1.0)
    assert paths.shape == (6, PRED, 2) and params.shape == (6, 2)
    straight = np.flatnonzero(params[:, 0] == 0)
    assert len(straight) == 2
    for i in straight:  # a zero turn rate is a straight line along the heading, at the lattice speed
        d = paths[i] - p0
        assert np.allclose(d[:, 0], 0, atol=1e-12)
        assert np.allclose(d[:, 1], params[i, 1] * np.arange(1, PRED + 1) / HZ)
    lengths = np.array([np.hypot(*np.diff(np.vstack([p0, p]), axis=0).T).sum() for p in paths])
    assert np.allclose(lengths, params[:, 1] * PRED / HZ, rtol=1e-3)  # speeds scale the length (chords of arcs)
    assert np.allclose(lengths[params[:, 1] == params[:, 1].max()] / lengths[params[:, 1] == params[:, 1].min()],
                       1.5 / 0.25)
    left = int(np.flatnonzero(params[:, 0] > 0)[0])  # counter-clockwise: heading +y turns toward -x
    assert paths[left, -1, 0] < p0[0]
    assert lattice_paths(p0, v0, PRED, 1 / HZ).shape == (64, PRED, 2)  # the default 8 x 8


def _scene(agent: tuple[float, float] | None, pred: int = PRED):
    """The robot walking +x at 1 m/s, reaching (0, 0) at the last observed step, and (where given) one agent
    standing still at `agent`, plus a far-away walker (so there is always an agent)."""
    t_len = OBS + pred
    t = (np.arange(t_len) - (OBS - 1)) / HZ
    robot = np.stack([t, np.zeros_like(t)], 1)[None]
    people = [np.stack([t * 0 + 30.0, t + 30.0], 1)]
    if agent is not None:
        people.append(np.tile(np.asarray(agent, float), (t_len, 1)))
    pos = np.stack(people)[None]
    mask = np.ones(pos.shape[:3], bool)
    return make_batch(pos, mask, np.zeros((1, len(people)), int), robot, np.ones((1, t_len), bool), OBS, pred)


def _ctrv():
    return registry.get("ctrv")()


def test_one_batched_predict_and_goal_straight_ahead(monkeypatch):
    model = _ctrv()
    calls = []
    real = type(model).predict

    def counting(self, batch, robot_future=None, **kw):
        calls.append((batch.size, None if robot_future is None else tuple(robot_future.shape)))
        return real(self, batch, robot_future=robot_future, **kw)

    monkeypatch.setattr(type(model), "predict", counting)
    b = _scene(None)
    paths = lattice_paths(np.zeros(2), np.array([1.0, 0.0]), PRED, 1 / HZ)
    table, pred = score_paths(model, b, paths, (5.0, 0.0), params=lattice(8, 8, 60.0, 1.0))
    assert calls == [(65, (65, PRED, 2))]  # 64 paths and the keep-course reference, one call
    assert pred.shape == (64, 1, PRED, 5)
    best = table.iloc[0]
    assert list(table["rank"]) == list(range(1, 65)) and table["cost"].is_monotonic_increasing
    end = paths[int(best.path), -1]
    assert abs(math.degrees(math.atan2(end[1], end[0]))) < 10  # heads to the goal
    assert best.speed_m_s == table["speed_m_s"].max() and best.intrusion_m == 0


def test_an_agent_on_the_straight_path_is_avoided():
    model = _ctrv()
    pred = 20  # 1.33 s: long enough to turn around an agent 1 m ahead
    paths = lattice_paths(np.zeros(2), np.array([1.0, 0.0]), pred, 1 / HZ)
    params = lattice(8, 8, 60.0, 1.0)
    weights = CostWeights(safety_m=0.5)
    free, _ = score_paths(model, _scene(None, pred), paths, (5.0, 0.0), weights, params)
    blocked, _ = score_paths(model, _scene((1.0, 0.0), pred), paths, (5.0, 0.0), weights, params)
    straightest = free.iloc[0]  # without the agent: the fastest, nearly straight path
    row = blocked.set_index("path").loc[int(straightest.path)]
    assert row.intrusion_m > 0.3  # ... which runs into the agent standing 1 m ahead
    best = blocked.iloc[0]
    assert int(best.path) != int(straightest.path) and best.intrusion_m == 0 and best.min_distance_m >= 0.5
    assert best.cost < row.cost


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    tr = synthetic_tracks(n_scenes=1, n_agents=4, duration_s=12, seed=3, robot=True)
    table = build_table(tr, StageSettings(), {"source": "tests/test_plan.py"})
    write_table(table, d / "table" / "synth.parquet")
    splits = split_windows(build_windows([table], WindowSpec(OBS, PRED, stride=4)))
    m = registry.get("ctrv")()
    m.fit(splits.train, splits.val)
    m.save(d / "ctrv")
    return d


def _run(*args: str):
    return CliRunner().invoke(main, list(args))


def test_cli_writes_its_files(data, tmp_path):
    out = tmp_path / "plan"
    r = _run("plan", "--model-dir", str(data / "ctrv"), "--data", str(data / "table"), "--scene", "scene0",
             "--at", "6", "--goal", "3,4", "--turn-rates", "4", "--speeds", "3", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert {p.name for p in out.iterdir()} == {"plan.png", "plan.json"}
    assert "| rank | turn rate (deg/s) |" in r.output and r.output.count("\n| ") >= 5
    j = json.loads((out / "plan.json").read_text())
    assert len(j["ranked"]) == 12 and j["best"] == j["ranked"][0] and j["goal"] == [3.0, 4.0]
    assert [x["rank"] for x in j["ranked"]] == list(range(1, 13))
    assert len(j["best"]["robot_path"]) == PRED
    assert j["precision"] == "float32"
    # CTRV predicts in float32 only: asking for bfloat16 is one line, exit 2, nothing written
    bad = _run("plan", "--model-dir", str(data / "ctrv"), "--data", str(data / "table"), "--scene", "scene0",
               "--at", "6", "--goal", "3,4", "--precision", "bfloat16", "--out", str(tmp_path / "never"))
    assert bad.exit_code == 2 and "float32 only" in bad.output and "Traceback" not in bad.output
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("goal", ["3", "a,b", "1,2,3", "nan,1"])
def test_bad_goal_is_one_line_exit_2_and_no_output(data, tmp_path, goal):
    out = tmp_path / "never"
    r = _run("plan", "--model-dir", str(data / "ctrv"), "--data", str(data / "table"), "--scene", "scene0",
             "--at", "6", "--goal", goal, "--out", str(out))
    assert r.exit_code == 2
    assert r.output.strip().startswith("trajkit: error: --goal") and len(r.output.strip().splitlines()) == 1
    assert not out.exists()


def test_the_figure_draws_the_best_paths_goal_and_candidates(data):
    from trajkit.eval.respond import load_scenario

    sc = load_scenario(data / "ctrv", data / "table", "scene0", 6.0, [])
    p = plan_mod.make_plan(sc, np.array([3.0, 4.0]), CostWeights(), 4, 3)
    ax = plan_mod.plan_figure(p).axes[0]
    gids = [ln.get_gid() for ln in ax.lines]
    assert "goal" in gids and sum(g.startswith("robot:#") for g in gids) == 5
    assert "candidates" in {c.get_gid() for c in ax.collections}


def test_disturbance_is_measured_against_keep_course_with_a_model_that_reads_the_plan():
    torch.manual_seed(0)
    model = registry.get("rrnn_vel")({"types": ["pedestrian"], "fallback_type": "pedestrian", "embed": 8,
                                      "edge_hidden": 8, "node_hidden": 8, "att_dim": 4})
    model.stats = {"mean": [0.0, 0.0], "std": [1.0, 1.0]}
    model.extra["motion_std"] = [0.1, 0.1]
    b = _scene((1.0, 0.5))
    params = lattice(3, 1, 60.0, 1.0)  # -60, 0, +60 deg/s at 1 m/s: the middle one is the keep-course path
    paths = lattice_paths(np.zeros(2), np.array([1.0, 0.0]), PRED, 1 / HZ, 3, 1)
    table = score_paths(model, b, paths, (5.0, 0.0), params=params)[0].set_index("path")
    assert table.loc[1, "disturbance_m"] < 1e-5
    assert table.loc[0, "disturbance_m"] > 1e-5 and table.loc[2, "disturbance_m"] > 1e-5


def test_crowding_counts_every_agent_inside_the_radius():
    """Two paths: one passes 0.5 m from one agent, the other 1.0 m from each of three; the closest-agent hinge
    prefers the second, the crowding sum (every agent inside the radius) the first."""
    from trajkit.planning.scoring import cost_table

    paths = np.zeros((2, 1, 2))
    mean = np.full((2, 3, 1, 2), 50.0)
    mean[0, 0, 0] = [0.5, 0.0]
    mean[1, :, 0] = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]
    goal = np.zeros(2)
    closest = cost_table(paths, mean, mean[0], goal, CostWeights(safety=1.0, disturbance=0.0, safety_m=1.5))
    crowd = cost_table(paths, mean, mean[0], goal, CostWeights(safety=0.0, crowding=1.0, disturbance=0.0,
                                                               safety_m=1.5))
    assert closest["path"].iloc[0] == 1 and crowd["path"].iloc[0] == 0
    assert crowd.set_index("path").loc[1, "crowding_m"] == pytest.approx(1.5)


def test_a_lookahead_past_the_horizon_holds_the_agents_at_their_last_prediction():
    """An agent 3 m ahead, a model horizon of 8 steps (0.53 s: no path reaches it) and arcs scored 3 s ahead: the
    look-ahead sees the straight path run into it; a path shorter than the horizon is refused."""
    from trajkit.core.errors import TrajkitError

    model = _ctrv()
    pred = 8
    params = lattice(9, 1, 60.0, 1.0)
    short = lattice_paths(np.zeros(2), np.array([1.0, 0.0]), pred, 1 / HZ, 9, 1)
    long = lattice_paths(np.zeros(2), np.array([1.0, 0.0]), 45, 1 / HZ, 9, 1)
    weights = CostWeights(safety_m=0.5, disturbance=0.0)
    near, _ = score_paths(model, _scene((3.0, 0.0), pred), short, (6.0, 0.0), weights, params)
    far, pred_g = score_paths(model, _scene((3.0, 0.0), pred), long, (6.0, 0.0), weights, params)
    straight = 4  # the middle turn rate of 9: 0 deg/s
    assert near.set_index("path").loc[straight, "intrusion_m"] == 0.0
    assert far.set_index("path").loc[straight, "intrusion_m"] > 0.3 and int(far.iloc[0].path) != straight
    assert pred_g.shape[2] == pred  # the model's own horizon is what it predicts
    with pytest.raises(TrajkitError, match="shorter than the model's horizon"):
        score_paths(model, _scene((3.0, 0.0), pred), short[:, :4], (6.0, 0.0), weights, params)


def test_the_lattice_stays_within_the_robots_own_top_speed(data, tmp_path):
    """Issue 25 item 10: no lattice path is faster than the controlled agent ever drove in its track (0.5 m/s in
    the test table) or than --max-speed."""
    assert np.allclose(lattice(1, 3, 60.0, 2.0, max_speed=1.0)[:, 1], [0.5, 0.75, 1.0])
    assert np.allclose(lattice(1, 3, 60.0, 2.0)[:, 1], [0.5, 1.75, 3.0])  # uncapped: 0.25x to 1.5x the reference
    args = ["plan", "--model-dir", str(data / "ctrv"), "--data", str(data / "table"), "--scene", "scene0", "--at",
            "6", "--goal", "3,4", "--turn-rates", "2", "--speeds", "3"]
    r = _run(*args, "--out", str(tmp_path / "a"))
    assert r.exit_code == 0, r.output
    speeds = [x["speed_m_s"] for x in json.loads((tmp_path / "a" / "plan.json").read_text())["ranked"]]
    assert max(speeds) == pytest.approx(0.5, abs=1e-6) and "the robot's top speed in its track: 0.50 m/s" in r.output
    r = _run(*args, "--max-speed", "0.3", "--out", str(tmp_path / "b"))
    assert max(x["speed_m_s"] for x in json.loads((tmp_path / "b" / "plan.json").read_text())["ranked"]) == \
        pytest.approx(0.3)
    r = _run(*args, "--max-speed", "0", "--out", str(tmp_path / "c"))
    assert r.exit_code == 2 and "--max-speed" in r.output and not (tmp_path / "c").exists()
