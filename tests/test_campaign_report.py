"""`trajkit campaign report` (trajkit.app.campaign_report, issue 24 item 4): tables of the finished runs with a line
per run, seed intervals and the paired robot ablation equal to hand-computed Student t intervals, a learning-curve
PNG per dataset, the report folder replaced whole, and a campaign with nothing finished still reported. The run
records and training logs are fabricated (no training), so the numbers are exact; one test reads a real run."""

from __future__ import annotations

import json
import math
import os

import pytest
from click.testing import CliRunner
from helpers_tables import synthetic_table
from scipy import stats

from trajkit.app import campaign as cp
from trajkit.app import campaign_report as rep
from trajkit.cli import main
from trajkit.eval.intervals import t_interval
from trajkit.models.training import CHECKPOINT_FILE, LOG_FILE
from trajkit.table.schema import write_table

SEEDS = (0, 1, 2)
# per-seed test values (seed 0, 1, 2) of rrnn_vel and of its no-robot twin on dataset a, horizon 8
BASE = {"ade": [0.50, 0.60, 0.80], "fde": [1.00, 1.20, 1.50], "ade_mean_fb": [0.40, 0.45, 0.50],
        "fde_mean_fb": [0.90, 1.00, 1.10]}
TWIN_DIFF = {"ade": [-0.20, -0.21, -0.19],  # twin better every seed, tightly: "the ablation better"
             "fde": [0.05, -0.04, 0.01],  # both signs: "not measurably apart"
             "ade_mean_fb": [0.02, -0.01, 0.00],  # both signs: "not measurably apart"
             "fde_mean_fb": [0.10, 0.12, 0.11]}  # model better every seed: "rrnn_vel better"


def _test_row(**metrics):
    row = {"dataset": "x", "group": "all", "agents": 96, "min_ade": 0.3, "min_fde": 0.6, "nll": 1.25,
           "col_i": 0.0125, "col_ii": 0.0, "col_robot": 0.5}
    row.update(metrics)
    row.setdefault("min_ade", row.get("ade"))
    return row


def _log(folder, epochs=3):
    folder.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps({"epoch": e, "train_loss": 3.0 - e, "val_loss": 3.5 - e, "rollout_ade": 0.5 / e,
                         "rollout_fde": 1.0 / e, "rollout_nll": 2.0 - e, "select": "rollout_fde", "steps": 10,
                         "train_windows": 160, "best": True}) for e in range(1, epochs + 1)]
    (folder / LOG_FILE).write_text("\n".join(lines) + "\n")


def _record(out, run_id, model, dataset, seed, test, converged=True, **extra):
    d = out / run_id
    rec = {"id": run_id, "tier": 1, "model": model, "dataset": dataset, "horizon": 8, "obs": 12, "fold": 0,
           "seed": seed, "epochs": 3, "steps": 1234, "windows_seen": 5678, "wall_s": 5400.0,
           "converged": converged, "stopped": {True: "converged", False: "max_epochs"}.get(converged,
                                                                                          "fitted (no optimiser)"),
           "best_epoch": 3, "select": "rollout_fde", "best_select_value": 0.3333, "test": test, "commit": "abc1234"}
    rec.update(extra)
    d.mkdir(parents=True, exist_ok=True)
    (d / cp.RUN_FILE).write_text(json.dumps(rec))
    if converged is not None:
        _log(d / "model")


def _campaign_file(tmp_path, models='["rrnn_vel", "rrnn_vel_norobot", "ctrv"]', seeds="[0, 1, 2]"):
    path = tmp_path / "c.toml"
    path.write_text(f"""[campaign]
name = "t"
out = "{tmp_path / 'state'}"
max_epochs = 2
min_steps = 1
k = 2

[[grid]]
models = {models}
datasets = {{ a = "{tmp_path / 'table_a'}", b = "{tmp_path / 'table_b'}" }}
horizons = [8]
seeds = {seeds}
""")
    return path


@pytest.fixture
def fabricated(tmp_path):
    """Dataset a: rrnn_vel and rrnn_vel_norobot finished on seeds 0-2, ctrv on seed 0 (fitted); dataset b:
    rrnn_vel seed 0 finished, seed 1 in progress (its log and checkpoint, and the live runner's lock on it)."""
    path = _campaign_file(tmp_path)
    out = tmp_path / "state"
    for i, s in enumerate(SEEDS):
        base = {m: v[i] for m, v in BASE.items()}
        _record(out, f"rrnn_vel@a_h8_f0_s{s}", "rrnn_vel", "a", s, _test_row(**base), converged=s != 2)
        twin = {m: base[m] + TWIN_DIFF[m][i] for m in BASE}
        _record(out, f"rrnn_vel_norobot@a_h8_f0_s{s}", "rrnn_vel_norobot", "a", s, _test_row(**twin))
    _record(out, "ctrv@a_h8_f0_s0", "ctrv", "a", 0, _test_row(ade=0.7, fde=1.4, ade_mean_fb=0.7, fde_mean_fb=1.4),
            converged=None, steps=0, windows_seen=0, wall_s=36.0, epochs=0, best_epoch=None, select=None,
            best_select_value=None)
    _record(out, "rrnn_vel@b_h8_f0_s0", "rrnn_vel", "b", 0, _test_row(ade=0.9, fde=1.8, ade_mean_fb=0.8,
                                                                      fde_mean_fb=1.6))
    _log(out / "rrnn_vel@b_h8_f0_s1" / "model", epochs=2)
    (out / "rrnn_vel@b_h8_f0_s1" / "model" / CHECKPOINT_FILE).write_bytes(b"")
    (out / cp.LOCK_FILE).write_text(json.dumps({"pid": os.getpid(), "run": "rrnn_vel@b_h8_f0_s1"}))
    return path


def _report(path, out):
    r = CliRunner().invoke(main, ["campaign", "report", str(path), "--out", str(out)])
    assert r.exit_code == 0, r.output
    return (out / rep.REPORT_FILE).read_text(), json.loads((out / rep.JSON_FILE).read_text())


def _t(values):
    n = len(values)
    mean = sum(values) / n
    half = stats.t.ppf(0.975, n - 1) * stats.tstd(values) / math.sqrt(n)
    return mean, mean - half, mean + half


def test_tables_run_lines_and_a_figure_per_dataset(tmp_path, fabricated):
    md, data = _report(fabricated, tmp_path / "report")
    assert "| rrnn_vel | 0 | 0.500 | 1.000 | 0.400 | 0.900 | 0.300 | 0.600 | 1.250 | 1.2 | 0.0 | 50.0 |" in md
    assert "| rrnn_vel_norobot | 2 | 0.610 | 1.510 | 0.500 | 1.210 |" in md
    assert "| ctrv | 0 | 0.700 | 1.400 | 0.700 | 1.400 |" in md
    assert ("- rrnn_vel seed 0: 1,234 optimiser steps, 5,678 windows, 1.50 h wall time, converged, kept epoch 3 by "
            "rollout_fde = 0.333, commit abc1234") in md
    assert "- rrnn_vel seed 2: 1,234 optimiser steps, 5,678 windows, 1.50 h wall time, stopped at max epochs," in md
    assert "- ctrv seed 0: 0 optimiser steps, 0 windows, 0.01 h wall time, fitted (no optimiser), commit abc1234" in md
    assert "### a, 8 predicted steps (12 observed)" in md and "### b, 8 predicted steps (12 observed)" in md
    assert "| rrnn_vel | seed 0: 1 seed, no interval | 0.900 | 1.800 | 0.800 | 1.600 |" in md  # dataset b
    assert "| ctrv | seed 0: 1 seed, no interval | 0.700 |" in md
    # 18 runs (3 models, 2 datasets, 3 seeds), 8 finished; b's rrnn_vel seed 1 running
    assert ("Not finished yet: 10 of 18 runs left (1 running, 0 failed: RUN/failed.json, 0 stopped and resumable, "
            "9 not started).") in md
    for ds in ("a", "b"):
        png = tmp_path / "report" / f"curves_{ds}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"](curves_{ds}.png)" in md
    assert "| rrnn_vel h8 s1 (running) | 2 |" in md  # the run in progress has its curve
    a = data["datasets"][0]
    assert a["figure"] == "curves_a.png" and [r["id"] for r in a["horizons"][0]["runs"]][:2] == [
        "rrnn_vel@a_h8_f0_s0", "rrnn_vel@a_h8_f0_s1"]
    assert data["finished"] == 8 and data["states"] == {"done": 8, "left": 9, "running": 1}


def test_the_seed_interval_is_the_student_t_interval_over_seeds(tmp_path, fabricated):
    md, data = _report(fabricated, tmp_path / "report")
    (summary,) = [s for s in data["datasets"][0]["horizons"][0]["seed_summaries"] if s["model"] == "rrnn_vel"]
    assert summary["seeds"] == [0, 1, 2]
    for m, values in BASE.items():
        mean, lo, hi = _t(values)
        got = summary["metrics"][m]
        assert got["seeds"] == 3 and (got["mean"], got["lo"], got["hi"]) == pytest.approx((mean, lo, hi), abs=1e-12)
    mean, lo, hi = _t(BASE["ade"])
    assert f"| rrnn_vel | 3 (0, 1, 2) | {mean:.3f} [{lo:.3f}, {hi:.3f}] |" in md
    iv = t_interval([1.0, 1.0])
    assert (iv.mean, iv.lo, iv.hi, iv.seeds) == (1.0, 1.0, 1.0, 2)
    with pytest.raises(ValueError):
        t_interval([1.0])


def test_the_robot_ablation_is_the_paired_difference_with_its_verdict(tmp_path, fabricated):
    md, data = _report(fabricated, tmp_path / "report")
    (ab,) = data["datasets"][0]["horizons"][0]["ablations"]
    assert (ab["model"], ab["twin"], ab["seeds"]) == ("rrnn_vel", "rrnn_vel_norobot", [0, 1, 2])
    expect = {}
    for m, d in TWIN_DIFF.items():
        mean, lo, hi = _t(d)
        got = ab["metrics"][m]
        assert (got["mean"], got["lo"], got["hi"]) == pytest.approx((mean, lo, hi), abs=1e-9)
        assert got["per_seed"] == pytest.approx(d, abs=1e-12)
        expect[m] = rep.APART if lo <= 0 <= hi else "rrnn_vel better" if mean > 0 else "the ablation better"
        assert got["verdict"] == expect[m]
    assert expect == {"ade": "the ablation better", "fde": rep.APART, "ade_mean_fb": rep.APART,
                      "fde_mean_fb": "rrnn_vel better"}
    mean, lo, hi = _t(TWIN_DIFF["fde_mean_fb"])
    assert f"{mean:+.3f} [{lo:+.3f}, {hi:+.3f}]: rrnn_vel better" in md
    assert md.count(rep.APART) == 2  # exactly the two intervals that hold 0
    assert "| rrnn_vel | rrnn_vel_norobot | 3 (0, 1, 2) |" in md
    assert data["datasets"][1]["horizons"][0]["ablations"] == []  # b: the twin did not finish


def test_an_existing_report_is_replaced_whole_and_other_folders_are_refused(tmp_path, fabricated):
    out = tmp_path / "report"
    _report(fabricated, out)
    (out / "stale.txt").write_text("from an older report")
    (tmp_path / "state" / "rrnn_vel@b_h8_f0_s0" / cp.RUN_FILE).unlink()
    md, data = _report(fabricated, out)
    assert not (out / "stale.txt").exists() and data["finished"] == 7
    assert sorted(p.name for p in out.iterdir()) == ["curves_a.png", "curves_b.png", "results.json", "results.md"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".report")]  # no staging folder left
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    for bad, message in ((other, "not a campaign report"), (tmp_path / "state", "the campaign's state or file"),
                         (tmp_path, "the campaign's state or file")):
        r = CliRunner().invoke(main, ["campaign", "report", str(fabricated), "--out", str(bad)])
        assert r.exit_code == 2 and message in r.output and "Traceback" not in r.output, r.output
    assert (other / "keep.txt").read_text() == "mine" and (tmp_path / "state" / "rrnn_vel@a_h8_f0_s0").is_dir()


def test_a_campaign_with_no_finished_run_still_reports(tmp_path):
    path = _campaign_file(tmp_path, models='["ctrv"]', seeds="[0]")
    md, data = _report(path, tmp_path / "report")
    assert rep.NONE_FINISHED in md and "Not finished yet: 2 of 2 runs left (0 running" in md
    assert "No learning curves for a" in md and data["finished"] == 0
    assert not list((tmp_path / "report").glob("*.png"))


def test_bad_campaign_files_are_one_line_like_status(tmp_path):
    r = CliRunner().invoke(main, ["campaign", "report", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r")])
    assert r.exit_code == 2 and "no such campaign file" in r.output and "Traceback" not in r.output
    path = _campaign_file(tmp_path, models='["no_such_model"]')
    for cmd in (["status", str(path)], ["report", str(path), "--out", str(tmp_path / "r")]):
        r = CliRunner().invoke(main, ["campaign", *cmd])
        assert r.exit_code == 2 and "no_such_model" in r.output and "Traceback" not in r.output, r.output
    assert not (tmp_path / "r").exists()


def test_a_real_finished_run_is_reported(tmp_path):
    """A campaign run of CTRV (fitted in a second) on a synthetic table: its record reads as the report expects."""
    write_table(synthetic_table(n_scenes=2, n_agents=4, duration_s=40, seed=3, robot=True), tmp_path / "table_a" /
                "t.parquet")
    path = _campaign_file(tmp_path, models='["ctrv"]', seeds="[0]")
    path.write_text(path.read_text().replace("k = 2\n", "k = 2\nmax_test_windows = 24\n"))
    r = CliRunner().invoke(main, ["campaign", "run", str(path), "--only", "@a_"])
    assert r.exit_code == 0 and "ctrv@a_h8_f0_s0: fitted" in r.output, r.output
    md, data = _report(path, tmp_path / "report")
    (row,) = data["datasets"][0]["horizons"][0]["runs"]
    assert row["id"] == "ctrv@a_h8_f0_s0" and row["test"]["fde_mean_fb"] > 0
    assert f"| ctrv | 0 | {row['test']['ade']:.3f} | {row['test']['fde']:.3f} |" in md
    assert "- ctrv seed 0: 0 optimiser steps, 0 windows," in md and "fitted (no optimiser), commit " in md
    assert "1 of 2 runs left" in md
