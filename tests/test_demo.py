"""`trajkit demo` end to end at a small size: herd bag -> fuse-lidar -> table -> bench -> Table 1 -> respond (the
mission, ending in a picture)."""

import json
from itertools import combinations

import numpy as np
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.models import registry
from trajkit.table.schema import read_table


def test_demo_runs_the_whole_mission(tmp_path, monkeypatch):
    from trajkit.eval import respond_figure
    from trajkit.models import pretrained

    monkeypatch.setenv(pretrained.ENV, str(tmp_path / "no_pretrained"))  # the bench's model, whatever is shipped

    drawn = []
    real = respond_figure.response_figure
    monkeypatch.setattr(respond_figure, "response_figure", lambda *a, **k: drawn.append(real(*a, **k)) or drawn[-1])
    out = tmp_path / "demo"
    r = CliRunner().invoke(main, ["demo", "--out", str(out), "--cows", "8", "--duration", "12", "--horizons", "8"])
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    for name in registry.names():
        assert f"| {registry.get(name).display_name} |" in r.output
    last = r.output.strip().splitlines()[-1]
    assert last.startswith("done in ") and "response figure" in last and "Table 1" in last
    assert (out / "bench" / "table1.md").is_file() and (out / "tracks_eval.md").is_file()
    assert (out / "respond" / "response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    j = json.loads((out / "respond" / "response.json").read_text())
    assert j["display_name"] == "RRNN-Vel" and j["reads_robot_plan"] and not j["same_for_every_path"]
    # the figure draws what the JSON records: each path's robot line and every agent's predicted means under it
    # (each line starts from where the robot or the agent is now)
    (fig,) = drawn
    lines = {ln.get_gid(): ln.get_xydata() for ln in fig.axes[0].lines}
    drawn_mean, json_mean = {}, {}
    for p in j["paths"]:
        robot = lines[f"robot:{p['name']}"]
        np.testing.assert_allclose(robot[0], j["robot"]["position"], atol=1e-6)
        np.testing.assert_allclose(robot[1:], p["robot_path"], atol=1e-6)
        assert p["agents"]
        json_mean[p["name"]] = np.array([a["mean"] for a in p["agents"].values()])
        drawn_mean[p["name"]] = np.array([lines[f"pred:{p['name']}:{aid}"][1:] for aid in p["agents"]])
        np.testing.assert_allclose(drawn_mean[p["name"]], json_mean[p["name"]], atol=1e-6)
    # and the drawn responses differ between two paths exactly where (and by what) the JSON's do
    differ = 0
    for a, b in combinations(json_mean, 2):
        in_json = float(np.abs(json_mean[a] - json_mean[b]).max())
        in_fig = float(np.abs(drawn_mean[a] - drawn_mean[b]).max())
        assert abs(in_fig - in_json) <= 2e-6, (a, b, in_fig, in_json)
        differ += in_json > 1e-6
    assert differ > 0  # RRNN-Vel reads the plan: some paths' drawn predictions are apart
    t = read_table(out / "table" / "herd.parquet")
    assert set(t.df["dataset"]) == {"arath"}
    assert set(t.df["agent_type"].astype(str)) == {"cow", "robot"}
    assert t.df.loc[t.df["agent_type"] == "robot", "controlled"].all()
    assert not t.df.loc[t.df["agent_type"] == "cow", "controlled"].any()


def test_demo_responds_with_the_shipped_herd_model_where_the_build_has_one(tmp_path, monkeypatch):
    """Issue 24 item 5: respond uses the shipped herd model when it is there and says so; else the bench's, saying
    that it is not converged."""
    from trajkit.app import demo
    from trajkit.models import pretrained

    monkeypatch.setenv(pretrained.ENV, str(tmp_path / "pre"))
    info = {"cache_dir": str(tmp_path / "bench_model"), "obs": 12, "horizon": 8}
    model, obs, pred, which = demo.respond_model(info)
    assert (model, obs, pred) == (info["cache_dir"], 12, 8) and "no shipped herd model" in which
    folder = tmp_path / "pre" / demo.SHIPPED_HERD
    folder.mkdir(parents=True)
    (folder / "model.json").write_text("{}")
    (folder / "card.json").write_text(json.dumps({"horizon": {"obs_len": 20, "pred_len": 12}, "steps": 4200,
                                                  "converged": True}))
    model, obs, pred, which = demo.respond_model(info)
    assert (model, obs, pred) == (demo.SHIPPED_HERD, 20, 12)
    assert which == f"the shipped herd model {demo.SHIPPED_HERD}: 4200 optimiser steps, converged"
    (folder / "card.json").write_text(json.dumps({"horizon": {"obs_len": 20, "pred_len": 12}, "steps": 9}))
    assert demo.respond_model(info)[3] == f"the shipped herd model {demo.SHIPPED_HERD}: 9 optimiser steps"
