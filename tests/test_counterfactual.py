"""Counterfactual accuracy (issue 13): the replay re-simulates one state under each robot path, and the metrics
score predicted responses against it. The analytic world's truth is known in closed form
(x_i(t) = x_i(0) + gain (r(t) - r(0))), so an oracle scores exactly 0 error and rank correlation 1, and a model that
ignores the robot cannot rank."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from trajkit.app.response_eval import evaluate_starts
from trajkit.app.response_starts import SCENARIOS, make_start, observed_agents, start_batch, start_paths
from trajkit.cli import main
from trajkit.eval.counterfactual import score_start
from trajkit.sim.counterfactual import branch, truth_tracks
from trajkit.sim.world import HerdConfig
from trajkit.table.batch import Prediction

OBS, PRED = 8, 12
GAIN = SCENARIOS["analytic"].gain


class Oracle:
    """Predicts the analytic world's closed form: each agent moves by gain times the robot's displacement."""

    def __init__(self, respond: bool = True) -> None:
        self.respond = respond

    def predict(self, batch, robot_future=None) -> Prediction:
        last = batch.pos[:, :, batch.obs_len - 1]  # [B, N, 2]
        r0 = batch.robot_pos[:, batch.obs_len - 1]  # [B, 2]
        fut = robot_future if self.respond else r0[:, None].expand(-1, batch.pred_len, -1)
        mu = last[:, :, None] + GAIN * (fut - r0[:, None])[:, None]
        sig = torch.full_like(mu, 0.1)
        return Prediction(params=torch.cat([mu, sig, torch.zeros_like(mu[..., :1])], dim=-1))


def test_analytic_truth_is_the_closed_form():
    start = make_start(SCENARIOS["analytic"], 0, OBS, PRED)
    paths = start_paths(start, 9, PRED)
    stacked = np.stack(list(paths.values()))
    truth = branch(start, stacked)
    expect = start.animals[None, :, -1, None] + GAIN * (stacked - start.robot[-1])[:, None]
    np.testing.assert_allclose(truth, expect, atol=1e-9)
    np.testing.assert_array_equal(branch(start, stacked), truth)  # the start is not changed by branching
    assert {"keep", "actual", "left", "right", "stop", "faster", "slower", "arc0", "arc1"} == set(paths)


def test_oracle_scores_perfectly_and_a_model_blind_to_the_robot_cannot_rank():
    rows, scores, meta = evaluate_starts({"oracle": Oracle(), "blind": Oracle(respond=False)}, SCENARIOS["analytic"],
                                   n_paths=8, n_starts=3, obs_len=OBS, pred_len=PRED)
    oracle, blind = rows
    assert oracle["cf_ade"] < 1e-5 and oracle["response_error"] < 1e-5
    assert oracle["spearman"] == pytest.approx(1.0) and oracle["top1"] == 1.0 and oracle["ranked_starts"] == 3
    # a constant prediction ties every path: its least-disturbing pick is right at the chance rate (1 of 7 here:
    # only `actual`, which the analytic robot drives as keep course, disturbs nothing)
    assert blind["spearman"] == 0.0 and blind["top1"] == pytest.approx(1 / 7) and blind["pred_disturbance"] == 0.0
    assert [m["seed"] for m in meta] == [10000, 10001, 10002] and all("skipped" not in m for m in meta)
    # the blind model's response error is the whole true disturbance it misses
    assert blind["response_error"] == pytest.approx(blind["true_disturbance"], rel=1e-6)
    assert blind["true_disturbance"] > 0.1


def test_score_start_by_hand():
    truth = np.zeros((3, 1, 2, 2))
    truth[1, 0, -1] = [1.0, 0.0]  # path 1 moves the agent 1 m, path 2 by 2 m
    truth[2, 0, -1] = [0.0, 2.0]
    pred = truth.copy()
    pred[1, 0, -1] = [3.0, 0.0]  # predicted to move it 3 m: the ranking is wrong
    s = score_start(pred, truth, ["keep", "a", "b"], "keep")
    assert s.spearman == pytest.approx(-1.0) and s.top1 == 0.0
    row = s.paths.set_index("path")
    assert row.loc["a", "cf_fde"] == pytest.approx(2.0) and row.loc["a", "response_error"] == pytest.approx(2.0)
    assert row.loc["b", "true_disturbance"] == pytest.approx(2.0)


def test_herd_replay_same_state_different_futures_and_none_response():
    cfg = SCENARIOS["herd-small"]
    start = make_start(cfg, 0, OBS, PRED)
    zones = start.world.flight_zones()
    assert (np.hypot(*(start.animals[:, -1] - start.robot[-1]).T) <= zones).any() and start.t0_s >= 10.0
    paths = np.stack(list(start_paths(start, 5, PRED).values()))
    a, b = branch(start, paths), branch(start, paths)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - a[:1]).max() > 1e-3  # the robot's path changes the herd's future
    agents = observed_agents(start.animals, start.robot)
    assert set(start.agents()) <= set(agents)  # within the radius at t0, or at an earlier observed step
    batch = start_batch(start, agents, OBS, PRED)
    assert 0 < batch.target[0].sum() <= len(agents) and bool(batch.has_robot[0])
    none = make_start(SCENARIOS["herd-none"], 0, OBS, PRED)
    c = branch(none, np.stack(list(start_paths(none, 5, PRED).values())))
    np.testing.assert_array_equal(c, np.broadcast_to(c[:1], c.shape))  # cows that ignore the robot: one future


def test_truth_tracks_hold_the_robot_and_nearby_cows():
    df = truth_tracks(HerdConfig(n_cows=10, duration_s=20.0, seed=1))
    robot = df[df.controlled]
    assert len(robot) == 300 and (robot.agent_type == "robot").all()
    assert set(df[~df.controlled].agent_type) == {"cow"}


def test_cli_errors_exit_2(tmp_path):
    r = CliRunner().invoke(main, ["eval-response", "--model-dir", str(tmp_path), "--scenario", "moon", "--out",
                                  str(tmp_path / "o")])
    assert r.exit_code == 2 and "unknown scenario" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["simulate", "herd-truth", "--out", str(tmp_path / "t"), "--seeds", "0"])
    assert r.exit_code == 2 and "--seeds" in r.output
    assert not (tmp_path / "t").exists()
    r = CliRunner().invoke(main, ["simulate", "herd-truth", "--out", str(tmp_path / "t"), "--first-seed", "-1"])
    assert r.exit_code == 2 and "--first-seed" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["eval-response", "--model-dir", str(tmp_path), "--paths", "2", "--out",
                                  str(tmp_path / "o")])
    assert r.exit_code == 2 and "--paths" in r.output


def test_eval_response_cli_end_to_end(tmp_path, monkeypatch):
    """A CTRV fitted on a small herd-truth table, judged on the analytic world: it cannot respond (rank 0)."""
    import json

    table = tmp_path / "table"
    assert CliRunner().invoke(main, ["simulate", "herd-truth", "--out", str(table), "--cows", "8", "--seeds", "2",
                                     "--duration", "20"]).exit_code == 0
    r = CliRunner().invoke(main, ["train", "--model", "ctrv", "--data", str(table), "--obs", "8", "--pred", "8",
                                  "--out", str(tmp_path / "ctrv")])
    assert r.exit_code == 0, r.output
    from trajkit.app import response_eval

    drawn = []
    real = response_eval.disturbance_figure
    monkeypatch.setattr(response_eval, "disturbance_figure", lambda *a: drawn.append(real(*a)) or drawn[-1])
    out = tmp_path / "eval"
    r = CliRunner().invoke(main, ["eval-response", "--model-dir", str(tmp_path / "ctrv"), "--scenario", "analytic",
                                  "--paths", "5", "--starts", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    rep = json.loads((out / "report.json").read_text())
    (row,) = rep["models"]
    assert row["model"] == "ctrv" and row["spearman"] == 0.0 and row["ranked_starts"] == 2
    assert "NaN" not in (out / "report.json").read_text()
    assert (out / "disturbance.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| ctrv |" in (out / "report.md").read_text()
    # the figure shows the report's points: true against predicted disturbance (mm) of every non-reference path of
    # every start, and CTRV, which cannot respond, on 0 (while the analytic world's truth does move)
    (fig,) = drawn
    (ax,) = fig.axes
    (pts,) = [c for c in ax.collections if c.get_gid() == "paths"]
    rows = [p for start in rep["per_start"]["ctrv"] for p in start if not p["reference"]]
    assert len(rows) == 2 * (5 - 1)
    want = 1000 * np.array([[p["true_disturbance"], p["pred_disturbance"]] for p in rows])
    np.testing.assert_allclose(pts.get_offsets(), want, rtol=1e-12)
    assert (want[:, 1] == 0).all() and want[:, 0].max() > 10.0
    assert ax.get_title().startswith("ctrv: ")
