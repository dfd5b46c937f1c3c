"""Fair scoring (issue 22): every model says whether it is generative; a deterministic model (CTRV, RED) is scored
on its one prediction under every protocol, for any seed and k; a generative one on the mean of its k draws, with
the mean-feedback roll-out beside it in every table; --robot-future is recorded where it was used."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_table

from trajkit.cli import main
from trajkit.eval.benchmark import lead_cell, lead_note
from trajkit.eval.evaluation import evaluate_model
from trajkit.models import registry
from trajkit.models.base import TrajectoryModel
from trajkit.models.training import TrainConfig
from trajkit.table.schema import write_table
from trajkit.table.windows import WindowSpec, build_windows, split_windows

DETERMINISTIC = {"ctrv", "red", "red_disp"}
"""The registered models scored on their one prediction: the paper's CTRV and RED (and RED's output variant)."""
PAIR = ["ade", "fde", "min_ade", "min_fde", "ade_mean_fb", "fde_mean_fb"]


@pytest.fixture(scope="module")
def splits():
    return split_windows(build_windows([synthetic_table(n_agents=5, duration_s=30.0, seed=4, robot=True)],
                                       WindowSpec(8, 8, stride=2)))


def test_every_model_declares_generative_and_a_deterministic_one_samples_its_prediction(splits):
    batch = splits.test.batch(range(3))
    for name in registry.names():
        cls = registry.get(name)
        assert isinstance(cls.generative, bool), name
        assert cls.generative == (name not in DETERMINISTIC), name
        if cls.generative:
            continue
        model = cls()
        with torch.no_grad():
            mean = model.predict(batch).params[..., :2]
            s = model.sample(batch, 4, seed=3)
        assert s.shape == (4, *mean.shape)
        for draw in s:  # k identical copies of the one prediction, whatever the seed
            assert torch.equal(draw, mean), name
        assert torch.equal(model.sample(batch, 4, seed=9), s), name
    assert registry.get("slstm").generative and registry.get("rrnn_vel").generative


def test_a_model_that_does_not_declare_it_is_refused():
    class Undeclared(TrajectoryModel):  # no generative attribute
        display_name = "U"

    with pytest.raises(TypeError, match="must declare generative"):
        registry.register("undeclared_for_test")(Undeclared)
    assert "undeclared_for_test" not in registry.names()


def test_a_deterministic_model_is_scored_on_its_one_prediction_for_any_seed_and_k(splits):
    model = registry.get("ctrv")()
    model.fit(splits.train, splits.val)
    test = splits.test.limit(40)
    a = evaluate_model(model, test, k=5, seed=0)
    b = evaluate_model(model, test, k=20, seed=7)
    z = evaluate_model(model, test, k=0)  # no sampling: the paper's pair is still its one prediction
    for rec in (b, z):
        np.testing.assert_array_equal(rec[PAIR].to_numpy(), a[PAIR].to_numpy())
    for m in ("ade", "fde"):  # its min-of-k and its mean-feedback roll-out are the one prediction too
        np.testing.assert_array_equal(a[m].to_numpy(), a[f"min_{m}"].to_numpy())
        np.testing.assert_array_equal(a[m].to_numpy(), a[f"{m}_mean_fb"].to_numpy())


def test_red_is_deterministic_and_red_sampled_is_red_scored_as_a_sampler(splits):
    assert registry.load_config("red_sampled") == registry.load_config("red")  # nothing but the scoring differs
    assert registry.base_of("red_sampled") == "red"
    red = registry.get("red")({"hidden": 8, "embed": 4})
    red.fit(splits.train, splits.val, TrainConfig(epochs=1, batch_size=32, max_train_windows=64, seed=0))
    sampled = registry.get("red_sampled")(red.config)
    sampled.net.load_state_dict(red.net.state_dict())
    sampled.set_data(splits.train)
    sampled.extra = dict(red.extra)
    test = splits.test.limit(20)
    det = evaluate_model(red, test, k=5, seed=1)
    gen = evaluate_model(sampled, test, k=5, seed=1)
    np.testing.assert_array_equal(det["ade_mean_fb"].to_numpy(), gen["ade_mean_fb"].to_numpy())  # one network
    np.testing.assert_array_equal(det["ade"].to_numpy(), det["ade_mean_fb"].to_numpy())
    assert (gen["ade"] != gen["ade_mean_fb"]).all() and (gen["min_ade"] <= gen["ade"]).all()
    again = evaluate_model(sampled, test, k=5, seed=2)
    assert not np.array_equal(again["ade"].to_numpy(), gen["ade"].to_numpy())  # its draws follow the seed


def _bench(tmp_path, data, out, *extra):
    r = CliRunner().invoke(main, ["bench", "--data", str(data), "--models", "ctrv", "--horizons", "8",
                                  "--out", str(tmp_path / out), *map(str, extra)])
    assert r.exit_code == 0, r.output
    return r.output, json.loads((tmp_path / out / "table1.json").read_text())


def test_a_ctrv_row_is_identical_for_any_seed_and_the_table_says_it_is_deterministic(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    write_table(synthetic_table(n_agents=4, duration_s=25.0, seed=2, robot=True), data / "synth.parquet")
    out0, rep0 = _bench(tmp_path, data, "s0", "--protocol", "paper", "--seed", "0")
    out5, rep5 = _bench(tmp_path, data, "s5", "--protocol", "paper", "--seed", "5", "--k", "3")
    rows0 = [r for r in rep0["results"] if r["model"] == "ctrv"]
    rows5 = [r for r in rep5["results"] if r["model"] == "ctrv"]
    assert rows0 == rows5 and rows0 and all(not r["generative"] for r in rows0)
    line = [ln for ln in out0.splitlines() if ln.startswith("| CTRV |")][0]
    assert line in out5.splitlines()  # the Table 1 row, character for character
    assert rep0["deterministic"] == ["ctrv"] and "deterministic rows (CTRV): their one prediction" in out0
    for r in rows0:
        assert r["ade"] == r["ade_mean_fb"] == r["min_ade"]
        assert {"col_i", "col_ii", "col_robot"} <= set(r)
    assert rep0["robot_future"] == "actual" and rep0["robot_radius"] == 0.5 and rep0["person_radius"] == 0.1
    assert "Collisions (% of targets" in out0
    # the robot future used is recorded, and under --protocol paper it is a departure from the paper's settings
    _, cv = _bench(tmp_path, data, "cv", "--protocol", "paper", "--robot-future", "cv", "--robot-radius", "1.5")
    assert cv["robot_future"] == "cv" and cv["robot_radius"] == 1.5 and "--robot-future cv" in cv["paper_departures"]
    r = CliRunner().invoke(main, ["bench", "--data", str(data), "--models", "ctrv", "--horizons", "8",
                                  "--robot-radius", "-1", "--out", str(tmp_path / "bad")])
    assert r.exit_code == 2 and "--robot-radius must be > 0 m" in r.output and "Traceback" not in r.output


def test_evaluate_records_the_kind_and_the_robot_future(splits, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    write_table(synthetic_table(n_agents=5, duration_s=30.0, seed=4, robot=True), data / "synth.parquet")
    model = registry.get("ctrv")()
    model.fit(splits.train, splits.val)
    model.save(tmp_path / "m")
    r = CliRunner().invoke(main, ["evaluate", "--model-dir", str(tmp_path / "m"), "--data", str(data),
                                  "--robot-future", "goal", "--out", str(tmp_path / "e")])
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "e" / "evaluation.json").read_text())
    assert rep["robot_future"] == "goal" and rep["generative"] is False and rep["robot_radius"] == 0.5
    assert rep["robot_future_replaced_targets"] > 0  # the synthetic robot is present throughout
    assert {"col_i", "col_ii", "col_robot"} <= set(rep["rows"][0])
    assert "deterministic: ade/fde (and min_*) its one prediction" in r.output
    models = CliRunner().invoke(main, ["models"])
    assert "ctrv\tCTRV\tpaper row\tdeterministic" in models.output
    assert "red_sampled\tRED (sampled)\tvariant of red\tgenerative" in models.output


def test_every_table_shows_both_roll_outs_of_a_generative_row():
    import pandas as pd

    sel = pd.DataFrame([{"ade": 0.5, "fde": 1.0, "ade_mean_fb": 0.4, "fde_mean_fb": 0.8}])
    assert lead_cell(sel, 20, generative=True) == "0.50 / 1.00 (fb 0.40 / 0.80)"
    assert lead_cell(sel, 20, generative=False) == "0.50 / 1.00"
    assert lead_cell(sel, 0, generative=True) == "0.40 / 0.80"  # k = 0: the mean-feedback pair leads
    note = lead_note(["ctrv", "red", "slstm"], 20, "cv")
    assert "generative rows (SLSTM): the mean of k = 20 roll-outs" in note
    assert "deterministic rows (CTRV, RED): their one prediction" in note and "--robot-future cv" in note
