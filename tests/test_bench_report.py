"""The one bench report type (issue 25 item 3, trajkit/eval/report.py): `trajkit bench` writes table1.json through
BenchReport (schema_version first), `trajkit table1` and `trajkit curves` read it back through the same model; a
report from before the schema reads as version 0 when its keys fit; a foreign, newer or malformed JSON is one line
naming the file and the key, exit code 2, no traceback, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from helpers_tables import synthetic_table

from trajkit.cli import main
from trajkit.eval.evaluation import METRICS
from trajkit.eval.report import SCHEMA_VERSION, BenchReport, load_report
from trajkit.table.schema import write_table


def _run(*args: str | Path):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> tuple[Path, Path]:
    """A table, and the --out folder of `bench --quick` of CTRV (no training) on it at horizon 8."""
    root = tmp_path_factory.mktemp("report")
    write_table(synthetic_table(n_scenes=1, n_agents=5, duration_s=40, seed=5, robot=True), root / "t" / "s.parquet")
    r = _run("bench", "--models", "ctrv", "--data", root / "t", "--horizons", "8", "--quick", "--out", root / "b")
    assert r.exit_code == 0, r.output
    return root / "t", root / "b"


def _one_line_error(r, *parts: str) -> None:
    """Exit code 2 and one line, `trajkit: error: ...`, holding every one of `parts`."""
    assert r.exit_code == 2, r.output
    assert r.output.startswith("trajkit: error: ") and r.output.strip().count("\n") == 0, r.output
    assert "Traceback" not in r.output and isinstance(r.exception, SystemExit)  # click's exit, not a crash
    for p in parts:
        assert p in r.output, (p, r.output)


def test_bench_writes_a_versioned_report_that_table1_reads_back(bench, tmp_path):
    _, out = bench
    text = (out / "table1.json").read_text()
    raw = json.loads(text)
    assert next(iter(raw)) == "schema_version" and raw["schema_version"] == SCHEMA_VERSION
    rep = load_report(out)
    assert isinstance(rep, BenchReport) and rep.path == out / "table1.json"
    assert rep.json_text() == text  # read and written again: the same bytes
    ctrv = next(r for r in rep.results if r.group == "all")
    assert (ctrv.model, ctrv.horizon, ctrv.generative) == ("ctrv", 8, False) and ctrv.agents > 0
    assert set(METRICS) <= set(type(ctrv).model_fields)
    assert rep.timings[0].cached is False and rep.timings[0].test_windows > 0
    r = _run("table1", out, "--out", tmp_path / "t.md")
    assert r.exit_code == 0, r.output
    md = (tmp_path / "t.md").read_text()
    assert f"| CTRV | {ctrv.ade:.2f} / {ctrv.fde:.2f} |" in md and f"| targets | {ctrv.agents} |" in md
    assert f"`{out / 'table1.json'}`: synth, horizons 8, protocol folds, k = 20, quick preset" in md
    r = _run("curves", out / "table1.json", "--out", tmp_path / "c.png")  # CTRV trains nothing: no logs
    _one_line_error(r, "table1.json: the report's models have no training logs")


def test_a_report_without_schema_version_reads_as_version_0(bench, tmp_path):
    _, out = bench
    new = json.loads((out / "table1.json").read_text())
    old = {k: v for k, v in new.items() if k not in ("schema_version", "deterministic", "robot_future",
                                                     "robot_radius", "person_radius")}  # as issue 21's bench wrote
    old["results"] = [{k: v for k, v in r.items() if k not in ("generative", "col_i", "col_ii", "col_robot")}
                      for r in new["results"]]
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "table1.json").write_text(json.dumps(old, indent=2))
    rep = load_report(tmp_path / "old")
    assert rep.schema_version == 0 and rep.robot_future == "actual" and rep.results[0].generative is None
    merged = [_run("table1", d).output.replace(str(d / "table1.json"), "R") for d in (out, tmp_path / "old")]
    assert merged[0] == merged[1] and "| CTRV |" in merged[0]


def test_foreign_newer_and_malformed_reports_are_one_line_exit_2(bench, tmp_path):
    table, out = bench
    r = _run("evaluate", "--model", "ctrv", "--data", table, "--k", "2", "--max-windows", "16", "--out",
             tmp_path / "ev")
    assert r.exit_code == 0, r.output
    good = json.loads((out / "table1.json").read_text())
    old_bad = {k: v for k, v in good.items() if k != "schema_version"}
    old_bad["results"] = [{**good["results"][0], "horizon": "8"}]
    cases = {
        "evaluation": (tmp_path / "ev" / "evaluation.json", ["ev/evaluation.json: not a valid bench report: data: "
                                                             "missing required key", "no schema_version"]),
        "empty": ({}, ["empty.json: not a valid bench report: data: missing required key", "no schema_version"]),
        "list": ([], ["list.json: not a bench report: expected a JSON object", "got list []"]),
        "newer": ({**good, "schema_version": SCHEMA_VERSION + 1, "results": "anything"},
                  [f"schema_version {SCHEMA_VERSION + 1} is of a newer trajkit", "rerun `trajkit bench`"]),
        "old_bad": (old_bad, ["results.0.horizon: expected an integer, got '8'", "no schema_version"]),
        "unknown": ({**good, "results": [{**good["results"][0], "minade": 1.0}]}, ["results.0.minade: unknown key"]),
        "inf": ({**good, "results": [{**good["results"][0], "ade": 1e999}]},
                ["results.0.ade: input should be a finite number"]),
        "k": ({**good, "k": -1}, ["k: input should be greater than or equal to 0"]),
        "timing": ({**good, "timings": [{"model": "ctrv"}]}, ["timings.0.horizon: missing required key"]),
    }
    for name, (body, parts) in cases.items():
        path = body if isinstance(body, Path) else tmp_path / f"{name}.json"
        if not isinstance(body, Path):
            path.write_text(json.dumps(body))
        r = _run("table1", out, path, "--out", tmp_path / f"{name}.md")
        _one_line_error(r, str(path.name), *parts)
        assert "newer trajkit" not in r.output or name == "newer"
        assert not (tmp_path / f"{name}.md").exists()  # nothing written
    r = _run("curves", tmp_path / "empty.json", "--out", tmp_path / "c.png")
    _one_line_error(r, "empty.json: not a valid bench report: data: missing required key")
    assert not (tmp_path / "c.png").exists()


def test_the_keys_of_the_schema_are_pinned_to_its_version():
    """A new, renamed or dropped key (a new metric in METRICS too) changes what older readers accept: bump
    SCHEMA_VERSION (and teach load_report the old one) when this fails."""
    result_type = BenchReport.model_fields["results"].annotation.__args__[0]
    timing_type = BenchReport.model_fields["timings"].annotation.__args__[0]
    keys = {"report": list(BenchReport.model_fields), "result": list(result_type.model_fields),
            "timing": list(timing_type.model_fields)}
    assert SCHEMA_VERSION == 1 and keys == {
        "report": ["schema_version", "data", "data_hash", "grid_hz", "protocol", "paper_departures", "folds", "quick",
                   "epochs", "max_train_windows", "max_val_windows", "max_test_windows", "k", "models", "obs",
                   "deterministic", "robot_future", "robot_radius", "person_radius", "horizons", "results", "timings"],
        "result": ["model", "display", "horizon", "obs", "dataset", "group", "generative", "agents", "ade", "fde",
                   "min_ade", "min_fde", "ade_mean_fb", "fde_mean_fb", "nll", "col_i", "col_ii", "col_robot"],
        "timing": ["model", "horizon", "obs", "held_out", "cache_dir", "pretrained", "cached", "fit_s", "load_s",
                   "epochs", "train_windows", "val_windows", "train_windows_per_s", "eval_s", "test_windows"]}


def test_the_folds_protocol_records_the_scenes_of_each_split(bench):
    """Issue 25 item 10: under --protocol folds every scene holds a test block, so the report names the scenes each
    split draws on (not every scene as "the test fold")."""
    _, out = bench
    folds = json.loads((out / "table1.json").read_text())["folds"]
    assert folds == {"train": ["synth/scene0"], "val": ["synth/scene0"], "test": ["synth/scene0"]}
