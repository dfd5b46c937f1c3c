"""What a new user tripped over (issue 25 item 10): `trajkit scenes` lists a table's scenes and when a controlled
agent is present; `train` says how many windows it used of how many; a refused resume names the setting that
differs; `evaluate --k 0` leads with the mean-feedback roll-out and records what it scored; agent types a model never
trained on are said."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from click.testing import CliRunner
from helpers_tables import synthetic_table, synthetic_tracks

from trajkit.cli import main
from trajkit.models import registry
from trajkit.models.training import differences
from trajkit.table.schema import write_table
from trajkit.table.stages import StageSettings, build_table

SMALL = ["--epochs", "1", "--max-train-windows", "32", "--batch-size", "16"]


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    root = tmp_path_factory.mktemp("newuser")
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=40, seed=3, robot=True), root / "a" / "t.parquet")
    tracks = synthetic_tracks(n_scenes=1, n_agents=3, duration_s=30, seed=4, robot=True)
    tracks = tracks[~(tracks.controlled & (tracks.t > 20.0))]  # the robot leaves after 20 s
    tracks = pd.concat([tracks, synthetic_tracks(n_scenes=1, n_agents=2, duration_s=10, seed=5)
                        .assign(scene="alone")])
    write_table(build_table(tracks, StageSettings(hz=15.0), {"source": "test"}), root / "b" / "t.parquet")
    return root


def test_scenes_lists_spans_and_the_controlled_agents_presence(tables):
    r = _run("scenes", tables / "b", "--json")
    assert r.exit_code == 0, r.output
    rows = {x["scene"]: x for x in json.loads(r.output)}
    assert set(rows) == {"scene0", "alone"}
    s0, alone = rows["scene0"], rows["alone"]
    assert s0["controlled"] and s0["agents"] == 3 and s0["types"] == "biker, pedestrian, skater"
    assert s0["from_s"] == pytest.approx(0.0) and s0["to_s"] == pytest.approx(30 - 1 / 15, abs=0.07)
    assert s0["controlled_to_s"] == pytest.approx(20.0, abs=0.07)
    assert s0["controlled_share"] == pytest.approx(20 / 30, abs=0.01)
    assert not alone["controlled"] and alone["controlled_share"] == 0.0 and alone["controlled_from_s"] is None
    md = _run("scenes", tables / "b").output
    assert "2 scene(s), 1 with a controlled agent" in md and "| synth | scene0 |" in md
    r = _run("scenes", tables / "missing")
    assert r.exit_code == 2 and "no such folder" in r.output


def test_train_says_how_many_windows_it_used_and_a_refused_resume_names_what_differs(tables, tmp_path):
    out = tmp_path / "red"
    r = _run("train", "--model", "red", "--data", tables / "a", "--out", out, *SMALL)
    assert r.exit_code == 0, r.output
    assert "red: 32 of " in r.output and " train windows / " in r.output
    r = _run("train", "--model", "red", "--data", tables / "a", "--out", out, "--obs", 20, "--pred", 12, "--resume",
             *SMALL)
    assert r.exit_code == 2, r.output
    assert "horizon.obs_len: 12 vs 20" in r.output and "horizon.pred_len: 8 vs 12" in r.output
    assert differences({"a": {"b": 1, "c": 2}}, {"a": {"b": 1, "c": 3}, "d": 4}) == ["a.c: 2 vs 3",
                                                                                 "d: '(none)' vs 4"]


def test_evaluate_with_k_0_leads_with_the_mean_feedback_roll_out_and_records_what_it_scored(tables, tmp_path):
    model = tmp_path / "rrnn"
    cfg = tmp_path / "small.toml"
    cfg.write_text("[model]\nembed = 8\nedge_hidden = 8\nnode_hidden = 8\natt_dim = 8\n")
    r = _run("train", "--model", "rrnn_vel", "--config", cfg, "--data", tables / "a", "--out", model, *SMALL)
    assert r.exit_code == 0, r.output
    r = _run("evaluate", "--model-dir", model, "--data", tables / "a", "--k", 0, "--out", tmp_path / "ev")
    assert r.exit_code == 0, r.output
    header = next(x for x in r.output.splitlines() if x.startswith("| dataset"))
    overall = next(x for x in r.output.splitlines() if x.startswith("| synth | all |"))
    assert "k = 0" in r.output and "min_ade" not in header and "| ade_mean_fb | fde_mean_fb |" in header
    assert "nan" not in overall  # (a group with no agents, such as "within 2 m" here, stays nan)
    ev = json.loads((tmp_path / "ev" / "evaluation.json").read_text())
    assert (ev["obs_len"], ev["pred_len"], ev["k"]) == (12, 8, 0) and ev["windows"] > 0
    assert ev["model_source"]["spec"] == str(model) and ev["notes"] == []


def test_agent_types_never_seen_in_training_are_said(tables, tmp_path):
    m = registry.get("rrnn_vel")({"embed": 8, "edge_hidden": 8, "node_hidden": 8, "att_dim": 8})
    m.extra.update(types=["pedestrian"], fallback_type="pedestrian")
    note = m.unseen_types_note(["pedestrian", "biker", "robot", "skater"])
    assert note == ("agent type(s) biker, skater never seen in training (its types: pedestrian): predicted with the "
                    "pedestrian networks")
    assert m.unseen_types_note(["pedestrian", "robot"]) == ""
    assert registry.get("ctrv")().unseen_types_note(["biker"]) == ""  # one model for every type
    tracks = synthetic_tracks(n_scenes=2, n_agents=1, duration_s=40, seed=6, robot=True)  # agent 0: pedestrian
    write_table(build_table(tracks, StageSettings(hz=15.0), {"source": "test"}), tmp_path / "ped" / "t.parquet")
    cfg = tmp_path / "small.toml"
    cfg.write_text("[model]\nembed = 8\nedge_hidden = 8\nnode_hidden = 8\natt_dim = 8\n")
    model = tmp_path / "rrnn"
    r = _run("train", "--model", "rrnn_vel", "--config", cfg, "--data", tmp_path / "ped", "--out", model, *SMALL)
    assert r.exit_code == 0, r.output
    r = _run("evaluate", "--model-dir", model, "--data", tables / "a", "--k", 0, "--out", tmp_path / "ev")
    assert r.exit_code == 0, r.output
    assert "note: agent type(s) biker, skater never seen in training" in r.output
    assert any("never seen in training" in n for n in json.loads((tmp_path / "ev" / "evaluation.json")
                                                                 .read_text())["notes"])
