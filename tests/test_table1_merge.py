"""`trajkit table1`: bench reports merged into one Table 1 (trajkit/eval/table1_merge.py)."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from trajkit.cli import main


def _report(folder: Path, dataset: str, horizons: list[int], k: int = 20, fde: float = 0.5) -> Path:
    """A small bench report of the shape `trajkit bench` writes, for ctrv and rrnn_vel. Every figure is distinct and
    known: ade 0.1 h, fde `fde` h, the mean-feedback pair 0.3 h and 0.7 h, each times 1 (ctrv) or 0.5 (rrnn_vel) and
    1 (all targets) or 2 (within 5 m); 10 targets in all, 4 within 5 m (rrnn_vel scored one fewer)."""
    results = []
    for h in horizons:
        for model, scale, fewer in (("ctrv", 1.0, 0), ("rrnn_vel", 0.5, 1)):
            for group, g, n in (("all", 1.0, 10), ("within 5 m", 2.0, 4)):
                results.append({"model": model, "display": model, "horizon": h, "obs": 20, "dataset": dataset,
                                "group": group, "agents": n - fewer, "ade": 0.1 * h * scale * g,
                                "fde": fde * h * scale * g, "ade_mean_fb": 0.3 * h * scale * g,
                                "fde_mean_fb": 0.7 * h * scale * g})
    folder.mkdir(parents=True)
    (folder / "table1.json").write_text(json.dumps(
        {"results": results, "k": k, "data": f"out/{dataset}", "protocol": "paper", "horizons": horizons,
         "paper_departures": ["--epochs 3"]}))
    return folder


def test_reports_merge_into_one_table_with_their_budgets(tmp_path):
    a = _report(tmp_path / "a", "herd", [8, 20])
    b = _report(tmp_path / "b", "citr", [12])
    res = CliRunner().invoke(main, ["table1", str(a), str(b / "table1.json"), "--out", str(tmp_path / "t.md")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "t.md").read_text()
    all_part, close_part = md.split("targets: within 5 m")
    assert "| Model | herd 8 | herd 20 | citr 12 |" in all_part
    assert "| CTRV | 0.80 / 4.00 | 2.00 / 10.00 | 1.20 / 6.00 |" in all_part  # ade 0.1 h, fde 0.5 h
    assert "| RRNN-Vel | 0.40 / 2.00 | 1.00 / 5.00 | 0.60 / 3.00 |" in all_part
    assert "| CTRV | 1.60 / 8.00 | 4.00 / 20.00 | 2.40 / 12.00 |" in close_part  # within 5 m: twice the figures
    assert "| RRNN-Vel | 0.80 / 4.00 | 2.00 / 10.00 | 1.20 / 6.00 |" in close_part
    assert "| targets | 10 | 10 | 10 |" in all_part and "| targets | 4 | 4 | 4 |" in close_part  # the most scored
    assert "3.60" not in md  # k = 20: the sampled pair, never the mean-feedback one (0.3 h = 3.60 at 12 steps)
    assert "--epochs 3" in md and str(a / "table1.json") in md


def test_a_result_in_two_reports_or_a_bad_report_is_one_line_exit_2(tmp_path):
    a = _report(tmp_path / "a", "herd", [8])
    b = _report(tmp_path / "b", "herd", [8, 12])
    res = CliRunner().invoke(main, ["table1", str(a), str(b)])
    assert res.exit_code == 2 and "both hold ctrv on herd at 8 steps" in res.output
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "table1.json").write_text("{not json")
    res = CliRunner().invoke(main, ["table1", str(bad)])
    assert res.exit_code == 2 and "bad/table1.json: not a readable bench report" in res.output
    (bad / "table1.json").write_text(json.dumps({"results": [], "k": 20, "data": "x"}))
    res = CliRunner().invoke(main, ["table1", str(bad)])
    assert res.exit_code == 2 and "not a valid bench report: protocol: missing required key" in res.output
    res = CliRunner().invoke(main, ["table1", str(tmp_path / "none")])
    assert res.exit_code == 2 and "none/table1.json: no bench report there" in res.output
    assert "Traceback" not in res.output


def test_every_malformed_report_is_one_line_and_mixed_k_is_refused(tmp_path):
    a = _report(tmp_path / "a", "herd", [8])
    good = json.loads((a / "table1.json").read_text())
    cases = {"list": ([1, 2], "not a bench report"),
             "results": ({**good, "results": {"x": 1}}, "results: expected an array"),
             "entry": ({**good, "results": ["x"]}, "results.0: expected a table"),
             "lacks": ({**good, "results": [{"model": "ctrv", "dataset": "d", "horizon": 8}]}, "0.group: missing"),
             "horizon": ({**good, "results": [{**good["results"][0], "horizon": "8"}]}, "0.horizon: expected an int"),
             "k": ({**good, "k": None}, "k: expected an integer"),
             "fde": ({**good, "results": [{**good["results"][0], "fde": "x"}]}, "results.0.fde: expected a number"),
             "huge": ('{"results": [{"model": "ctrv", "dataset": "d", "horizon": 8, "group": "all", "ade": 1e999}], '
                      '"k": 20, "data": "x", "protocol": "paper"}', "results.0.ade: input should be a finite number"),
             "model": ({**good, "results": [{**good["results"][0], "model": ["x"]}]}, "0.model: expected a str"),
             "agents": ({**good, "results": [{**good["results"][0], "agents": 1.5}]}, "0.agents: expected an int"),
             "departures": ({**good, "paper_departures": "x"}, "paper_departures: expected an array")}
    for name, (body, msg) in cases.items():
        d = tmp_path / name
        d.mkdir()
        (d / "table1.json").write_text(body if isinstance(body, str) else json.dumps(body))
        res = CliRunner().invoke(main, ["table1", str(d)])
        assert res.exit_code == 2 and msg in res.output and "Traceback" not in res.output, (name, res.output)
    zero = _report(tmp_path / "zero", "citr", [12], k=0)
    res = CliRunner().invoke(main, ["table1", str(a), str(zero)])
    assert res.exit_code == 2 and "different measures" in res.output
    res = CliRunner().invoke(main, ["table1", str(a), "--out", str(a / "table1.json")])
    assert res.exit_code == 2 and "is one of the bench reports read" in res.output
    assert json.loads((a / "table1.json").read_text()) == good
    md = tmp_path / "t1.md"
    md.write_text("not a report")
    res = CliRunner().invoke(main, ["table1", str(md)])
    assert res.exit_code == 2 and "t1.md: not a readable bench report" in res.output


def test_k_zero_reports_use_the_mean_feedback_pair_and_rows_show_their_targets(tmp_path):
    zero = _report(tmp_path / "zero", "citr", [12], k=0)
    res = CliRunner().invoke(main, ["table1", str(zero)])
    assert res.exit_code == 0, res.output
    # k = 0: ade_mean_fb / fde_mean_fb (0.3 h, 0.7 h; the sampled pair would read 1.20 / 6.00)
    assert "| CTRV | 3.60 / 8.40 |" in res.output and "| RRNN-Vel | 1.80 / 4.20 |" in res.output
    assert "| CTRV | 7.20 / 16.80 |" in res.output.split("targets: within 5 m")[1]
    assert "| targets | 10 |" in res.output and "| targets | 4 |" in res.output
    assert res.output.index("| CTRV |") < res.output.index("| RRNN-Vel |")  # the registry's order
