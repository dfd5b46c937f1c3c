"""`trajkit plan-loop`: the planner in closed loop on the herd simulator against driving straight (issue 13)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from trajkit.app.closed_loop import run_episode
from trajkit.cli import main
from trajkit.planning.loop import LoopSettings

SMALL = LoopSettings(cows=12, approach_m=12.0, max_s=40.0, turn_rates=3, speeds=2)


class KeepStill:
    """A model that predicts every agent stays where it was last seen (enough to exercise the planner)."""

    def predict(self, batch, robot_future=None):
        import torch

        from trajkit.table.batch import Prediction

        last = batch.pos[:, :, batch.obs_len - 1 : batch.obs_len].expand(-1, -1, batch.pred_len, -1)
        return Prediction(params=torch.cat([last, torch.ones_like(last), torch.zeros_like(last[..., :1])], -1))


def test_straight_reaches_the_goal_and_episodes_repeat():
    a = run_episode(0, "straight", None, SMALL, 8, 8)
    b = run_episode(0, "straight", None, SMALL, 8, 8)
    assert a.figures["reached"] and 0 < a.figures["time_to_goal_s"] <= SMALL.max_s
    np.testing.assert_array_equal(a.cows, b.cows)
    assert np.hypot(*(a.robot[-1] - a.goal)) <= 1.5
    # straight: the start-goal distance less the goal radius, where it stops (the history starts obs_len steps before)
    assert abs(a.figures["path_m"] - (np.hypot(*(a.robot[8] - a.goal)) - 1.5)) < 1.5 / 15 + 1e-9
    assert a.figures["time_to_goal_s"] == pytest.approx(a.figures["path_m"] / 1.0)


OBSTACLE, START, GOAL, ZONE = np.array([10.0, 0.0]), np.array([0.0, 0.0]), np.array([20.0, 0.0]), 3.0


@pytest.fixture()
def obstacle_world(monkeypatch):
    """A hand-built episode: one animal standing still (an AnalyticWorld of gain 0: it never moves, whatever the
    robot does) exactly half-way on the straight line from the start (0, 0) to the goal (20, 0), a 3 m flight
    zone; a second animal far off the route. Driving straight goes through the obstacle."""
    from trajkit.app import closed_loop
    from trajkit.sim.counterfactual import AnalyticWorld
    from trajkit.sim.world import HerdConfig

    def setup(m, s):
        cfg = HerdConfig(n_cows=2, duration_s=s.max_s, seed=0, flight_zone_m=ZONE)
        world = AnalyticWorld(np.stack([OBSTACLE, [10.0, 40.0]]), START, np.zeros(2), gain=0.0)
        return world, START.copy(), GOAL.copy(), cfg

    monkeypatch.setattr(closed_loop, "_setup", setup)


# Each metre inside the zone costs 100 m of progress: more than any path can gain (an arc of the 5 s look-ahead
# moves at most 5 m), so the planner never takes a path that enters the zone while one that keeps out exists (in
# open ground round one obstacle, one does). The obstacle held where it was last seen (KeepStill) is exactly where
# it is, so the driven path keeps out of the zone too.
AVOID = LoopSettings(cows=2, max_s=60.0, turn_rates=3, speeds=2, safety_weight=100.0)


@pytest.mark.parametrize("via", [0, 3])
def test_planner_goes_round_a_known_obstacle_that_straight_drives_through(obstacle_world, via):
    s = LoopSettings(**{**AVOID.__dict__, "via_headings": via})
    straight = run_episode(0, "straight", None, s, 8, 8)
    assert straight.figures["closest_m"] < 1e-9 and straight.figures["intrusion_cow_s"] > 0  # through it
    plan = run_episode(0, "plan", KeepStill(), s, 8, 8)
    f = plan.figures
    assert f["reached"] and np.hypot(*(plan.robot[-1] - GOAL)) <= 1.5  # it still gets there
    gap = np.hypot(*(plan.robot[8:] - OBSTACLE).T)  # from the start on
    assert gap.min() >= ZONE and f["closest_m"] >= ZONE and f["intrusion_cow_s"] == 0.0  # never inside the zone
    assert f["path_m"] > 20.0 - 1.5 + 0.5  # a detour: longer than the straight line to the goal's radius
    assert np.isfinite(f["plan_ms"]) and f["plan_ms"] > 0


def test_planner_and_straight_start_from_the_same_world():
    short = LoopSettings(**{**SMALL.__dict__, "max_s": 1.0})
    plan = run_episode(0, "plan", KeepStill(), short, 8, 8)
    straight = run_episode(0, "straight", None, short, 8, 8)
    # same world, same start, same observed history: only the policy differs
    np.testing.assert_array_equal(plan.cows[:9], straight.cows[:9])
    np.testing.assert_array_equal(plan.robot[:9], straight.robot[:9])


def test_cli_writes_the_report_and_figure(tmp_path, monkeypatch):
    from trajkit.app import closed_loop

    drawn = []
    real = closed_loop.episode_figure
    monkeypatch.setattr(closed_loop, "episode_figure", lambda eps, zone: drawn.append((eps, real(eps, zone))) or
                        drawn[-1][1])
    out = tmp_path / "loop"
    r = CliRunner().invoke(main, ["plan-loop", "--episodes", "1", "--cows", "8", "--max-s", "30", "--out", str(out)])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "report.json").read_text())
    assert [s["policy"] for s in rep["summary"]] == ["straight"]
    assert (out / "episode.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| straight |" in (out / "report.md").read_text()
    # what the figure shows is the episode the report describes
    ((episodes, fig),) = drawn
    (ep,) = episodes
    (row,) = rep["episodes"]
    (ax,) = fig.axes
    lines = {ln.get_gid(): ln for ln in ax.lines if ln.get_gid()}
    np.testing.assert_array_equal(lines["robot"].get_xydata(), ep.robot)
    goal = lines["goal"].get_xydata()[0]
    np.testing.assert_array_equal(goal, ep.goal)
    # the drawn path ends at the drawn goal exactly when the report says the goal was reached (30 s is too short here)
    assert (np.hypot(*(ep.robot[-1] - goal)) <= 1.5) == row["reached"] is False
    assert sum(ln.get_gid() is None and len(ln.get_xdata()) == len(ep.cows) for ln in ax.lines) == 8  # each cow
    assert f"{row['intrusion_cow_s']:.1f} cow-s" in ax.get_title() and f"{row['cows_intruded']} cows" in ax.get_title()
    assert "goal missed" in ax.get_title()
    driven = lines["robot"].get_xydata()[rep["obs_len"]:]  # from the start on (after the observed history)
    assert row["path_m"] == pytest.approx(np.hypot(*np.diff(driven, axis=0).T).sum())
    bad = CliRunner().invoke(main, ["plan-loop", "--episodes", "0", "--out", str(tmp_path / "x")])
    assert bad.exit_code == 2 and "--episodes" in bad.output and not (tmp_path / "x").exists()


@pytest.mark.parametrize("args,word", [(["--replan-s", "0"], "--replan-s"), (["--max-s", "-1"], "--max-s"),
                                       (["--safety-weight", "-1"], "safety")])
def test_bad_settings_exit_2_before_running(tmp_path, args, word):
    r = CliRunner().invoke(main, ["plan-loop", "--episodes", "1", *args, "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and word in r.output and "Traceback" not in r.output
    assert not (tmp_path / "x").exists()


def test_paired_against_straight_pairs_by_episode():
    import pandas as pd

    from trajkit.app.closed_loop import paired_against_straight

    straight = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    plan = [9.0, 18.0, 27.0, 36.0, 45.0, 54.0]  # 10 % fewer in every episode
    rows = [{"episode": m, "policy": "straight", "intrusion_cow_s": v} for m, v in enumerate(straight)]
    rows += [{"episode": m, "policy": "plan:x", "intrusion_cow_s": v} for m, v in reversed(list(enumerate(plan)))]
    rows += [{"episode": m, "policy": "plan:same", "intrusion_cow_s": v} for m, v in enumerate(straight)]
    got = {r["policy"]: r for r in paired_against_straight(pd.DataFrame(rows))}
    x = got["plan:x"]
    assert x["mean_diff"] == pytest.approx(-3.5) and x["fewer_in"] == 6 and x["episodes"] == 6
    assert x["ci95"][0] < -3.5 < x["ci95"][1] < 0
    assert x["wilcoxon_p"] == pytest.approx(0.03125)  # exact two-sided p of 6 negative differences
    same = got["plan:same"]
    assert same["mean_diff"] == 0 and same["wilcoxon_p"] is None and same["fewer_in"] == 0


def test_via_paths_go_through_their_waypoint_to_the_goal():
    from trajkit.planning.loop import via_paths

    p, goal = np.array([0.0, 0.0]), np.array([20.0, 0.0])
    routes = via_paths(p, goal, 3, 5.0, 15 * 40)  # 40 s at 1 m/s: long enough to arrive
    assert routes.shape == (3, 600, 2)
    step = np.hypot(*np.diff(np.concatenate([np.repeat(p[None, None], 3, 0), routes], 1), axis=1).transpose(2, 0, 1))
    assert np.all(step <= 1.0 / 15 + 1e-9)  # never faster than the cruise speed
    np.testing.assert_allclose(routes[:, -1], np.repeat(goal[None], 3, 0))  # they all end on the goal
    np.testing.assert_allclose(routes[1, 74], [5.0, 0.0], atol=1e-9)  # the middle one heads straight at it
    assert routes[0, 74, 1] < -4.0 and routes[2, 74, 1] > 4.0  # the outer ones swing 75 degrees out
