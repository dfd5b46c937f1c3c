"""The training campaign (trajkit.app.campaign, issue 24 item 1): the convergence rule, a campaign that trains and
scores its runs with its state on disk, a stopped run resumed from its checkpoint, and bad campaign files as one
line each."""

from __future__ import annotations

import json
import os
import shutil

import pytest
import torch
from click.testing import CliRunner
from helpers_tables import synthetic_table

from trajkit.app import campaign as cp
from trajkit.app import train_named
from trajkit.cli import main
from trajkit.core.errors import TrajkitError
from trajkit.models.training import CHECKPOINT_FILE, TrainConfig, converged, read_log
from trajkit.table.schema import write_table

SMALL = {"max_train_windows": 48, "max_val_windows": 24, "max_rollout_windows": 16, "batch_size": 16}


def _hist(scores, steps=120):
    return [{"epoch": i + 1, "rollout_fde": s, "steps": steps} for i, s in enumerate(scores)]


def test_converged_when_the_last_third_improves_by_at_most_the_plateau_after_min_steps():
    cfg = TrainConfig(plateau=0.01, min_steps=1000, select="rollout_fde")
    flat = _hist([1.0, 0.8, 0.7, 0.65, 0.6, 0.6, 0.599, 0.6, 0.598])  # last third: 0.598 vs 0.6 before: 0.3 %
    assert converged(flat, cfg)
    assert not converged(_hist([1.0, 0.8, 0.7, 0.65, 0.6, 0.6, 0.58, 0.57, 0.56]), cfg)  # still 7 % better
    assert not converged(_hist([1.0, 0.6], steps=1000), cfg)  # fewer than 3 epochs
    assert not converged(_hist([1.0, 0.8, 0.7, 0.65, 0.6, 0.6, 0.599, 0.6, 0.598], steps=100), cfg)  # 900 steps
    assert not converged(flat, TrainConfig(plateau=0.0, select="rollout_fde"))  # no rule: never
    nll = [{"epoch": i + 1, "rollout_nll": s, "steps": 500} for i, s in enumerate([-1.0, -1.5, -1.5])]
    assert converged(nll, TrainConfig(plateau=0.01, min_steps=1000, select="rollout_nll"))  # a negative metric
    diverged = _hist([1.0, 0.8, 0.7, 0.65, 0.6, 0.6, float("nan"), float("nan"), float("nan")])
    assert not converged(diverged, cfg)  # a last third of NaN has not converged (it diverged)


def test_the_convergence_rule_is_off_in_the_identity_by_default():
    """Models trained before the rule existed keep their cache keys; a resume may change the rule."""
    assert "plateau" not in TrainConfig().identity()
    assert TrainConfig(plateau=0.01, min_steps=10).identity()["plateau"] == 0.01
    assert "plateau" not in TrainConfig(plateau=0.01).resume_identity()


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    root = tmp_path_factory.mktemp("camp") / "table"
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=40, seed=3, robot=True), root / "t.parquet")
    return root


def _campaign(tmp_path, table, models='["red", "ctrv"]', extra="", grid_extra=""):
    path = tmp_path / "c.toml"
    path.write_text(f"""[campaign]
name = "t"
out = "{tmp_path / 'state'}"
max_epochs = 2
min_steps = 1
plateau = 0.01
k = 2
max_test_windows = 24
{extra}
[[grid]]
models = {models}
datasets = {{ synth = "{table}" }}
horizons = [8]
train = {{ {", ".join(f"{k} = {v}" for k, v in SMALL.items())} }}
cap_reason = "seconds per test"
{grid_extra}
""")
    return path


def test_a_campaign_trains_scores_and_records_each_run(tmp_path, table):
    path = _campaign(tmp_path, table)
    r = CliRunner().invoke(main, ["campaign", "status", str(path)])
    assert r.exit_code == 0, r.output
    assert "0 done, 0 running, 2 left" in r.output and "unknown (no run has trained yet)" in r.output
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 0, r.output
    assert "red@synth_h8_f0_s0: " in r.output and "ctrv@synth_h8_f0_s0: fitted (no optimiser)" in r.output
    rec = json.loads((tmp_path / "state" / "red@synth_h8_f0_s0" / "run.json").read_text())
    hist = read_log(tmp_path / "state" / "red@synth_h8_f0_s0" / "model")
    assert rec["steps"] == sum(h["steps"] for h in hist) > 0 and rec["epochs"] == len(hist) <= 2
    assert rec["windows_seen"] == sum(h["train_windows"] for h in hist) and rec["wall_s"] > 0
    assert rec["converged"] is (rec["stopped"] == "converged") and rec["stopped"] in ("converged", "max_epochs")
    assert rec["best_epoch"] == [h for h in hist if h["best"]][-1]["epoch"]  # the epoch whose weights were kept
    assert rec["test"]["fde_mean_fb"] > 0 and rec["commit"] and rec["train_overrides"] == SMALL
    assert not (tmp_path / "state" / "red@synth_h8_f0_s0" / "model" / CHECKPOINT_FILE).exists()
    assert json.loads((tmp_path / "state" / "ctrv@synth_h8_f0_s0" / "run.json").read_text())["converged"] is None
    r = CliRunner().invoke(main, ["campaign", "status", str(path)])
    assert "2 done, 0 running, 0 left" in r.output and "| red@synth_h8_f0_s0 | 1 | done |" in r.output
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 0 and "nothing left to run" in r.output
    assert not (tmp_path / "state" / cp.LOCK_FILE).exists()


def test_a_stopped_run_resumes_from_its_checkpoint(tmp_path, table):
    """A run stopped after its first epoch (its checkpoint on disk) is resumable, and the campaign continues it:
    its first epoch is the one already trained."""
    path = _campaign(tmp_path, table, models='["red"]')
    camp = cp.load_campaign(path)
    (run,) = camp.runs
    model_dir = camp.out / run.id / "model"
    train_named("red", str(table), 12, 8, model_dir, seed=0, epochs=1, patience=0, plateau=0.01, min_steps=1,
                **SMALL)
    first = read_log(model_dir)
    (model_dir / "model.json").unlink()  # as if stopped before the run's end
    assert cp.run_state(camp, run, None) == "stopped"
    assert "1 resumable" in cp.status(path)
    cp.run_campaign(path)
    hist = read_log(model_dir)
    assert len(hist) == 2  # epoch 1 from the checkpoint, epoch 2 trained now (max_epochs 2)
    assert hist[0] == first[0]  # timings included: the epoch was taken over, not trained again
    assert cp.run_state(camp, run, None) == "done"


@pytest.mark.parametrize(("models", "grid_extra", "message"), [
    ('["no_such_model"]', "", "no_such_model"),
    ('["red"]', "folds = [1]", "only fold 0"),
    ('["red"]', "horizons = [9]", "not the paper's"),
])
def test_bad_campaign_files_are_one_line(tmp_path, table, models, grid_extra, message):
    path = _campaign(tmp_path, table, models=models)
    if grid_extra:
        path.write_text(path.read_text().replace("horizons = [8]\n", "") + grid_extra + "\n")
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 2 and message in r.output and "Traceback" not in r.output, r.output
    assert not (tmp_path / "state").exists()


def test_missing_files_caps_without_a_reason_and_a_second_runner_are_refused(tmp_path, table):
    r = CliRunner().invoke(main, ["campaign", "status", str(tmp_path / "nope.toml")])
    assert r.exit_code == 2 and "no such campaign file" in r.output
    path = _campaign(tmp_path, table)
    path.write_text(path.read_text().replace('cap_reason = "seconds per test"', ""))
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 2 and "cap_reason" in r.output
    path = _campaign(tmp_path, table)
    (tmp_path / "state").mkdir()
    (tmp_path / "state" / cp.LOCK_FILE).write_text(json.dumps({"pid": os.getppid(), "run": "x"}))
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 2 and "already running" in r.output
    assert "| red@synth_h8_f0_s0 | 1 | left |" in CliRunner().invoke(main, ["campaign", "status", str(path)]).output


def test_a_run_listed_again_is_trained_once_and_a_missing_table_is_skipped(tmp_path, table):
    path = _campaign(tmp_path, table, models='["ctrv"]')
    text = path.read_text()
    again = text[text.index("[[grid]]"):].replace("horizons = [8]", "horizons = [8]\ntier = 2")
    missing = again.replace(f'synth = "{table}"', f'gone = "{tmp_path / "no_table"}"')
    path.write_text(text + "\n" + again + "\n" + missing)
    camp = cp.load_campaign(path)
    assert [r.id for r in camp.runs] == ["ctrv@synth_h8_f0_s0", "ctrv@gone_h8_f0_s0"]
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 0, r.output
    assert "ctrv@gone_h8_f0_s0: skipped: no table at" in r.output and "ctrv@synth_h8_f0_s0: fitted" in r.output


def test_a_run_listed_again_may_differ_in_workers_but_not_in_what_it_computes(tmp_path, table):
    """workers (processes, the same curve) is how a run uses the machine; batch_size changes what it learns."""
    path = _campaign(tmp_path, table, models='["red"]')
    text = path.read_text()
    tier2 = text[text.index("[[grid]]"):].replace("horizons = [8]", "horizons = [8]\ntier = 2")
    path.write_text(text + "\n" + tier2.replace("batch_size = 16", "batch_size = 16, workers = 2"))
    assert [r.id for r in cp.load_campaign(path).runs] == ["red@synth_h8_f0_s0"]
    path.write_text(text + "\n" + tier2.replace("batch_size = 16", "batch_size = 8"))
    r = CliRunner().invoke(main, ["campaign", "status", str(path)])
    assert r.exit_code == 2 and "listed twice with different tables or train settings" in r.output, r.output


def test_a_run_stops_when_converged_before_max_epochs(tmp_path, table):
    """With a learning rate of 0 the selection metric never moves: the rule stops the run after 3 epochs."""
    path = _campaign(tmp_path, table, models='["red"]')
    path.write_text(path.read_text().replace("max_epochs = 2", "max_epochs = 6")
                    .replace("batch_size = 16 }", "batch_size = 16, lr = 0.0 }"))
    cp.run_campaign(path)
    rec = json.loads((tmp_path / "state" / "red@synth_h8_f0_s0" / "run.json").read_text())
    assert (rec["epochs"], rec["stopped"], rec["converged"]) == (3, "converged", True)


@pytest.mark.parametrize(("old", "new", "message"), [
    ('models = ["red", "ctrv"]', "models = []", "hold no run"),
    ("batch_size = 16 }", 'batch_size = 16, select = "val_loss" }', "never the teacher-forced loss"),
])
def test_empty_campaigns_and_a_teacher_forced_selection_are_refused(tmp_path, table, old, new, message):
    path = _campaign(tmp_path, table)
    path.write_text(path.read_text().replace(old, new))
    for cmd in ("run", "status"):
        r = CliRunner().invoke(main, ["campaign", cmd, str(path)])
        assert r.exit_code == 2 and message in r.output and "Traceback" not in r.output, r.output


def test_a_run_that_fails_is_recorded_and_the_others_go_on(tmp_path, table):
    """A run that cannot train (here: a table of one 3 s scene, too short for a 12 + 8 window) is one line, its
    error in RUN/failed.json, and the next run still trains."""
    short = tmp_path / "short"
    write_table(synthetic_table(n_scenes=1, n_agents=3, duration_s=3, seed=1), short / "t.parquet")
    path = _campaign(tmp_path, table, models='["ctrv"]')
    path.write_text(path.read_text().replace(f'datasets = {{ synth = "{table}" }}',
                                             f'datasets = {{ short = "{short}", synth = "{table}" }}'))
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 0, r.output
    assert "ctrv@short_h8_f0_s0: failed: " in r.output and "ctrv@synth_h8_f0_s0: fitted" in r.output
    failed = json.loads((tmp_path / "state" / "ctrv@short_h8_f0_s0" / cp.FAILED_FILE).read_text())
    assert failed["id"] == "ctrv@short_h8_f0_s0" and "windows" in failed["error"]
    out = CliRunner().invoke(main, ["campaign", "status", str(path)]).output
    assert "| ctrv@short_h8_f0_s0 | 1 | failed |" in out and "1 failed" in out


def test_finished_runs_move_to_results_whole_and_a_run_left_unmoved_moves_next_time(tmp_path, table):
    """With [campaign] results, a finished run leaves `out` for `results` (model, eval, run.json; no checkpoint),
    which is what status, finished_run and the done rule read; a run finished in `out` but not moved (a runner
    ended between the two) is moved by the next runner, not trained again."""
    path = _campaign(tmp_path, table, models='["red", "ctrv"]', extra=f'results = "{tmp_path / "kept"}"')
    r = CliRunner().invoke(main, ["campaign", "run", str(path), "--max-runs", "1"])
    assert r.exit_code == 0, r.output
    camp = cp.load_campaign(path)
    red = next(x for x in camp.runs if x.model == "red")
    kept = tmp_path / "kept" / red.id
    assert (kept / "run.json").is_file() and (kept / "model" / "weights.pt").is_file()
    assert (kept / "eval" / "evaluation.json").is_file() and not (kept / "model" / CHECKPOINT_FILE).exists()
    assert not (tmp_path / "state" / red.id).exists()
    assert cp.run_state(camp, red, None) == "done" and cp.finished_run(camp, "red", "synth", 8, 0)[1] == kept / "model"
    assert "finished runs in" in cp.status(path) and "1 done" in cp.status(path)
    shutil.move(kept, tmp_path / "state" / red.id)  # as if the runner ended after run.json, before the move
    assert cp.run_state(camp, red, None) == "done"
    r = CliRunner().invoke(main, ["campaign", "run", str(path)])
    assert r.exit_code == 0 and "red@" not in r.output and "ctrv@synth_h8_f0_s0: fitted" in r.output
    assert (kept / "run.json").is_file() and not (tmp_path / "state" / red.id).exists()
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == sorted(x.id for x in camp.runs)
    from trajkit.app.pretrained_pack import best_seeds

    assert best_seeds(path) == {"red@synth_h8": kept}  # packaging reads finished runs where they are
    r = CliRunner().invoke(main, ["campaign", "report", str(path), "--out", str(tmp_path / "report")])
    assert r.exit_code == 0 and "2 of 2 runs finished" in r.output, r.output
    assert "finished runs in" in (tmp_path / "report" / "results.md").read_text()


def test_a_finished_copy_is_never_replaced_and_stale_staging_is_removed(tmp_path, table):
    """A runner killed while removing a moved run's source (run.json left, weights gone) must not replace the
    complete copy in `results`; a half-staged move (core.io.atomic_dir's .RUN.xxxx holder) is removed at start;
    a grid cannot set the device (the runner does), and a lock written on another machine is not a live runner."""
    path = _campaign(tmp_path, table, models='["ctrv"]', extra=f'results = "{tmp_path / "kept"}"')
    assert CliRunner().invoke(main, ["campaign", "run", str(path)]).exit_code == 0
    camp = cp.load_campaign(path)
    (run,) = camp.runs
    kept = tmp_path / "kept" / run.id
    before = sorted(p.relative_to(kept) for p in kept.rglob("*"))
    half = tmp_path / "state" / run.id
    half.mkdir(parents=True)
    shutil.copy(kept / "run.json", half / "run.json")  # what a half-removed source can look like
    (tmp_path / "kept" / f".{run.id}.x1y2").mkdir()
    (tmp_path / "kept" / f".{run.id}.x1y2" / "junk").write_text("partial")
    assert CliRunner().invoke(main, ["campaign", "run", str(path)]).exit_code == 0
    assert sorted(p.relative_to(kept) for p in kept.rglob("*")) == before and not half.exists()
    assert [p.name for p in (tmp_path / "kept").iterdir()] == [run.id]
    path.write_text(path.read_text().replace("train = { ", 'train = { device = "cpu", '))
    r = CliRunner().invoke(main, ["campaign", "status", str(path)])
    assert r.exit_code == 2 and "campaign run --device" in r.output
    (tmp_path / "state" / cp.LOCK_FILE).write_text(json.dumps({"pid": os.getpid(), "host": "elsewhere", "run": "x"}))
    assert cp.runner_lock(tmp_path / "state") is None


@pytest.mark.parametrize("results", ["state", "state/kept", "."])
def test_results_cannot_overlap_the_state_folder(tmp_path, table, results):
    path = _campaign(tmp_path, table, extra=f'results = "{(tmp_path / results).resolve()}"')
    r = CliRunner().invoke(main, ["campaign", "status", str(path)])
    assert r.exit_code == 2 and "give finished runs a folder of their own" in r.output


def test_the_runner_says_how_runs_use_the_machine_and_records_it(tmp_path, table):
    """`campaign run --workers 1` replaces the grids' workers (a resource, not a result) and run.json records the
    device and workers used; a device this machine lacks, or workers with a GPU, is one line and exit 2."""
    path = _campaign(tmp_path, table, models='["red"]', grid_extra="")
    path.write_text(path.read_text().replace("train = { ", "train = { workers = 2, "))
    r = CliRunner().invoke(main, ["campaign", "run", str(path), "--workers", "1"])
    assert r.exit_code == 0, r.output
    rec = json.loads((tmp_path / "state" / "red@synth_h8_f0_s0" / "run.json").read_text())
    assert rec["resources"] == {"device": "cpu", "workers": 1} and rec["train_overrides"]["workers"] == 2
    assert cp.resources_for("cpu") == {"device": "cpu"}
    if not torch.cuda.is_available():
        r = CliRunner().invoke(main, ["campaign", "run", str(path), "--device", "cuda"])
        assert r.exit_code == 2 and "--device" in r.output and "Traceback" not in r.output


def test_a_gpu_runner_trains_each_run_in_one_process(monkeypatch):
    monkeypatch.setattr("trajkit.models.device.check_device", torch.device)  # as on a machine with a GPU
    assert cp.resources_for("cuda") == {"device": "cuda", "workers": 1}
    assert cp.resources_for("cuda:0", 1) == {"device": "cuda:0", "workers": 1}
    with pytest.raises(TrajkitError, match="one process"):
        cp.resources_for("cuda", 2)


def test_time_left_comes_from_the_same_model_and_dataset_never_from_another_dataset():
    """A DUT run costs tens of CITR runs: status must not project one dataset's pace onto another."""
    from types import SimpleNamespace

    camp = SimpleNamespace(config=SimpleNamespace(max_epochs=100, min_steps=1000))
    dut = SimpleNamespace(model="rrnn_vel", dataset="dut", horizon=12)
    citr_done = [{"model": "rrnn_vel", "dataset": "citr", "horizon": 12, "wall_s": 1800.0}]
    assert cp._estimate(camp, dut, [], citr_done) is None  # nothing known about DUT yet
    ctrv_done = [{"model": "ctrv", "dataset": "dut", "horizon": 12, "wall_s": 5.0}]
    assert cp._estimate(camp, dut, [], ctrv_done) is None  # another model's pace on the table is no guide either
    own = [{"steps": 100, "train_s": 500.0, "val_s": 50.0, "rollout_s": 50.0}] * 2  # 600 s an epoch
    assert cp._estimate(camp, dut, own, citr_done) == 13 * 600.0  # 15 epochs for 1.5 x min_steps, 2 done
    dut_done = citr_done + [{"model": "rrnn_vel", "dataset": "dut", "horizon": 20, "wall_s": 36000.0}]
    assert cp._estimate(camp, dut, own, dut_done) == 36000.0 - 1200.0  # another horizon of the same table
