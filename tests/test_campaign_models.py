"""The models of a training campaign's finished runs (trajkit.app.campaign.finished_run, issue 22): a run's model
folder is found once its run.json is written and not before; bench/plan_worth.py and bench/robot_sensitivity.py
with --campaign score the finished seeds, train nothing and name each run they skip."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path
from types import ModuleType

import pytest
from helpers_tables import synthetic_table

from trajkit.app import campaign as cp
from trajkit.app import train_named
from trajkit.table.schema import write_table

ROOT = Path(__file__).resolve().parents[1]
TINY = {"max_train_windows": 16, "max_val_windows": 8, "max_rollout_windows": 8, "batch_size": 16}
FINISHED = ("rrnn_vel@synth_h8_f0_s0", "rrnn_vel_norobot@synth_h8_f0_s0", "rrnn_vel@synth_h8_f0_s1")
UNFINISHED = "rrnn_vel_norobot@synth_h8_f0_s1"  # trained, not yet scored: no run.json; seed 2 has not started


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory) -> Path:
    """A campaign of rrnn_vel and its ablation over seeds 0-2 at 8 steps, its state fabricated: one model trained
    in seconds and copied to the FINISHED runs (with a run.json) and to UNFINISHED (without)."""
    root = tmp_path_factory.mktemp("campaign_models")
    table = root / "table"
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=40, seed=3, robot=True), table / "t.parquet")
    trained = root / "trained"
    train_named("rrnn_vel", str(table), 12, 8, trained, seed=0, epochs=1, patience=0, **TINY)
    path = root / "c.toml"
    path.write_text(f"""[campaign]
name = "t"
out = "{root / 'state'}"
max_epochs = 1
min_steps = 1

[[grid]]
models = ["rrnn_vel", "rrnn_vel_norobot"]
datasets = {{ synth = "{table}" }}
horizons = [8]
seeds = [0, 1, 2]
""")
    for run_id in (*FINISHED, UNFINISHED):
        shutil.copytree(trained, root / "state" / run_id / "model")
    for run_id in FINISHED:
        (root / "state" / run_id / cp.RUN_FILE).write_text(json.dumps({"id": run_id}) + "\n")
    return path


def _bench(name: str) -> ModuleType:
    """A bench script as a module (bench/ is no package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_finished_runs_are_found_and_unfinished_or_unlisted_ones_are_none(campaign_file):
    camp = cp.load_campaign(campaign_file)
    run, model_dir = cp.finished_run(camp, "rrnn_vel", "synth", 8, 1)
    assert run is not None and run.id == "rrnn_vel@synth_h8_f0_s1" and run.data == str(camp.runs[0].data)
    assert model_dir == camp.out / run.id / "model" and (model_dir / "model.json").is_file()
    run, model_dir = cp.finished_run(camp, "rrnn_vel_norobot", "synth", 8, 1)
    assert run is not None and run.id == UNFINISHED and model_dir is None  # a model folder, but no run.json
    run, model_dir = cp.finished_run(camp, "rrnn_vel", "synth", 8, 2)
    assert run is not None and model_dir is None  # not started
    for args in (("rrnn_vel_es", "synth", 8, 0), ("rrnn_vel", "citr", 8, 0), ("rrnn_vel", "synth", 12, 0),
                 ("rrnn_vel", "synth", 8, 3)):
        assert cp.finished_run(camp, *args) == (None, None)  # the campaign lists no such run


def test_plan_worth_scores_the_finished_seeds_and_names_the_skipped_runs(campaign_file, tmp_path, capsys):
    _bench("plan_worth").main(["--campaign", str(campaign_file), "--horizons", "8,12", "--seeds", "0,1,2",
                               "--test-windows", "16", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert f"skipped: {UNFINISHED} not finished" in out
    assert "skipped: rrnn_vel@synth_h8_f0_s2 not finished" in out
    assert "skipped: rrnn_vel_norobot@synth_h8_f0_s2 not finished" in out
    assert "skipped: synth at 12 steps: no seed of 0,1,2" in out  # the campaign has no 12-step run
    assert "| synth | 8 | 0 (1 of 3) | all |" in out and "Traceback" not in out
    report = json.loads((tmp_path / "plan_worth_synth_campaign_t_h8_12.json").read_text())
    assert report and {e["seeds"] for e in report} == {"0 (1 of 3)"} and not list(tmp_path.glob("synth_*"))


def test_robot_sensitivity_skips_models_the_campaign_lacks(campaign_file, tmp_path, capsys):
    _bench("robot_sensitivity").main(["--campaign", str(campaign_file), "--horizons", "8", "--seeds", "0,1,2",
                                      "--test-windows", "16", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "skipped: rrnn_vel_es: no run in campaign" in out and f"skipped: {UNFINISHED} not finished" in out
    assert "| synth | 12+8 | rrnn_vel | 0,1 |" in out and "| synth | 12+8 | rrnn_vel_norobot | 0 |" in out
    report = json.loads((tmp_path / "sensitivity_campaign_t_h8.json").read_text())
    assert [(r["model"], r["seeds"]) for r in report] == [("rrnn_vel", [0, 1]), ("rrnn_vel_norobot", [0])]
    assert all(r["interval"]["ade"] is not None for r in report)
