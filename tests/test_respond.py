"""`trajkit respond`: candidate robot paths, one batched prediction per path, the Fig. 4-style figure and its files,
on a small synthetic table with a robot; each user mistake is one line, exit code 2 and no output folder."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from helpers_tables import synthetic_tracks
from matplotlib.image import AxesImage
from matplotlib.patches import Ellipse

from trajkit.cli import main
from trajkit.eval.respond import build_paths, load_scenario, predict_responses
from trajkit.eval.respond_figure import find_background, response_figure
from trajkit.models import registry
from trajkit.models.training import TrainConfig
from trajkit.planning.paths import RobotState, family_path
from trajkit.table.schema import write_table
from trajkit.table.stages import StageSettings, build_table
from trajkit.table.windows import WindowSpec, build_windows, split_windows

OBS, PRED = 12, 8
PATHS = ["actual", "keep", "left", "right", "stop"]
MATRIX = [[0.5, 0.0, -20.0], [0.0, -0.5, 20.0], [0.0, 0.0, 1.0]]  # 80 x 80 px image over [-20, 20] m


def _run(*args: str):
    return CliRunner().invoke(main, list(args))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """scene0: the robot follows agent 0, 1.5 s behind (so it is close to someone); scene1: no robot. scene0 has
    a pixel -> world matrix in the metadata, and a reference image under `root`."""
    d = tmp_path_factory.mktemp("respond")
    tr = synthetic_tracks(n_scenes=2, n_agents=5, duration_s=20, seed=5, robot=True)
    tr = tr[~(tr["controlled"] & (tr["scene"] == "scene1"))].copy()
    rob = tr["controlled"].to_numpy()
    a0 = tr[(tr["agent_id"] == 0) & (tr["scene"] == "scene0")]
    t = tr.loc[rob, "t"].to_numpy()
    tr.loc[rob, "x"] = np.interp(t - 1.5, a0["t"], a0["x"])
    tr.loc[rob, "y"] = np.interp(t - 1.5, a0["t"], a0["y"]) + 0.5
    table = build_table(tr, StageSettings(), {"source": "tests/test_respond.py",
                                              "transforms": {"scene0": {"matrix": MATRIX, "method": "matrix"}}})
    write_table(table, d / "table" / "synth.parquet")
    img = np.zeros((80, 80, 3), np.uint8)
    img[:40, :40] = (0, 0, 255)  # top-left quarter red (BGR): x < 0, y > 0 in metres
    (d / "raw" / "scene0").mkdir(parents=True)
    cv2.imwrite(str(d / "raw" / "scene0" / "reference.png"), img)
    splits = split_windows(build_windows([table], WindowSpec(OBS, PRED, stride=4)))
    ctrv = registry.get("ctrv")()
    ctrv.fit(splits.train, splits.val)
    ctrv.save(d / "ctrv")
    rrnn = registry.get("rrnn_vel")({"embed": 16, "edge_hidden": 16, "node_hidden": 16, "att_dim": 8,
                                      "fused": False})
    rrnn.fit(splits.train, splits.val, TrainConfig(epochs=1, batch_size=32, max_train_windows=48,
                                                   max_val_windows=16, patience=1))
    rrnn.save(d / "rrnn")
    return d


def _response(data, model: str, paths=PATHS, k: int = 4, paths_file=None):
    sc = load_scenario(data / model, data / "table", "scene0", 8.0, list(paths))
    return predict_responses(sc, build_paths(sc, list(paths), paths_file, 30.0), k=k, seed=0)


def test_cli_writes_every_file_and_prints_a_summary(data, tmp_path):
    out = tmp_path / "resp"
    r = _run("respond", "--model-dir", str(data / "rrnn"), "--data", str(data / "table"), "--scene", "scene0",
             "--at", "8", "--k", "3", "--root", str(data / "raw"), "--out", str(out))
    assert r.exit_code == 0, r.output
    assert {p.name for p in out.iterdir()} == {"response.png", "response.svg", "response.json", "response.parquet"}
    assert "| path | mean shift vs actual at final step (mm) |" in r.output
    for name in PATHS:
        assert f"| {name} | " in r.output
    j = json.loads((out / "response.json").read_text())
    assert [p["name"] for p in j["paths"]] == PATHS
    assert abs(j["last_observed_t_s"] - 8.0) < 1 / 15 + 1e-9 and j["reads_robot_plan"] is True
    agents = j["paths"][0]["agents"]
    assert agents and all(len(a["mean"]) == PRED and len(a["sigma"]) == PRED for a in agents.values())
    assert j["background"]["placed"] == "extent"
    df = pd.read_parquet(out / "response.parquet")
    assert list(df.columns) == ["path", "agent_id", "step", "t", "x", "y", "sigma_x", "sigma_y", "rho"]
    assert len(df) == len(PATHS) * len(agents) * PRED
    assert set(df["agent_id"].astype(str)) == set(agents) and (df["agent_id"] >= 0).all()  # the table's ids
    assert df["step"].min() == 1 and df["step"].max() == PRED
    # the recorded future is the table's
    robot = pd.read_parquet(data / "table" / "synth.parquet").query("controlled and scene == 'scene0'")
    frames = j["start_frame"] + OBS + np.arange(PRED)
    truth = robot.set_index("frame").loc[frames, ["x", "y"]].to_numpy()
    assert np.allclose(j["paths"][0]["robot_path"], truth, atol=1e-5)


def test_figure_has_paths_predictions_ellipses_samples_and_legend(data):
    r = _response(data, "rrnn")
    fig = response_figure(r)
    ax = fig.axes[0]
    gids = [ln.get_gid() for ln in ax.lines]
    n_agents = r.mean.shape[1]
    assert n_agents > 0
    assert sorted(g for g in gids if g.startswith("robot:") and g not in ("robot:observed", "robot:now")) == \
        sorted(f"robot:{n}" for n in PATHS)  # one line per robot path
    assert sum(g.startswith("pred:") for g in gids) == len(PATHS) * n_agents
    ellipses = [p for p in ax.patches if isinstance(p, Ellipse)]
    assert len(ellipses) == len(PATHS) * n_agents
    assert {c.get_gid() for c in ax.collections} == {f"samples:{n}" for n in PATHS}
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert all(f"robot path: {n}" in labels for n in PATHS)
    assert ax.get_aspect() == 1.0 and ax.get_xlabel() == "x (m)"
    assert "ignores" not in ax.get_title()
    keep, stop = r.names.index("keep"), r.names.index("stop")
    assert np.abs(r.mean[keep] - r.mean[stop]).max() > 1e-6  # RRNN-Vel reads the plan
    assert not r.same_for_every_path


def test_a_model_that_ignores_the_plan_says_so(data, tmp_path):
    r = _response(data, "ctrv", k=0)
    assert r.same_for_every_path and r.samples is None
    assert np.array_equal(r.mean[r.names.index("keep")], r.mean[r.names.index("stop")])
    fig = response_figure(r)
    assert "CTRV ignores the robot's plan: the same prediction for every path" in fig.axes[0].get_title()
    out = tmp_path / "c"
    res = _run("respond", "--model-dir", str(data / "ctrv"), "--data", str(data / "table"), "--scene", "scene0",
               "--at", "8", "--k", "0", "--out", str(out))
    assert res.exit_code == 0, res.output
    assert "ignores the robot's plan" in res.output


def test_paths_from_a_csv_file(data, tmp_path):
    sc = load_scenario(data / "rrnn", data / "table", "scene0", 8.0, ["keep"])
    p0 = sc.robot.position
    rows = [f"swerve,{s},{p0[0] + 0.1 * s:.4f},{p0[1] + 0.05 * s * s:.4f}" for s in range(PRED, 0, -1)]
    f = tmp_path / "paths.csv"
    f.write_text("path,step,x,y\n" + "\n".join(rows) + "\n")
    out = tmp_path / "o"
    r = _run("respond", "--model-dir", str(data / "rrnn"), "--data", str(data / "table"), "--scene", "scene0",
             "--at", "8", "--paths", "keep", "--paths-file", str(f), "--k", "2", "--out", str(out))
    assert r.exit_code == 0, r.output
    j = json.loads((out / "response.json").read_text())
    assert [p["name"] for p in j["paths"]] == ["keep", "swerve"]
    want = [[p0[0] + 0.1 * s, p0[1] + 0.05 * s * s] for s in range(1, PRED + 1)]
    assert np.allclose(j["paths"][1]["robot_path"], want, atol=1e-4)
    assert "| swerve | " in r.output


def test_background_image_is_placed_through_the_matrix(data):
    r = _response(data, "ctrv", paths=["stop"], k=0)
    bg = find_background("synth", "scene0", r.scenario.transform, data / "raw")
    assert bg.how == "extent" and bg.extent == pytest.approx((-20.25, 19.75, -19.75, 20.25))
    ax = response_figure(r, bg).axes[0]
    (im,) = [a for a in ax.get_images() if isinstance(a, AxesImage)]
    assert im.get_gid() == "background"
    arr = im.get_array()
    assert tuple(arr[0, 0]) == (255, 0, 0) and tuple(arr[-1, -1]) == (0, 0, 0)  # RGB, north up
    assert find_background("synth", "scene0", None, data / "raw").image is None  # no matrix: no background


def test_built_in_families():
    state = RobotState(position=np.array([1.0, 2.0]), velocity=np.array([2.0, 0.0]), recorded=None)
    keep = family_path("keep", state, PRED, 15.0, 30.0)
    assert np.allclose(keep[-1], [1.0 + 2.0 * PRED / 15, 2.0])
    assert np.allclose(family_path("faster", state, PRED, 15.0, 30.0)[-1] - [1, 2], 1.5 * (keep[-1] - [1, 2]))
    assert np.allclose(family_path("stop", state, PRED, 15.0, 30.0), [1.0, 2.0])
    left, right = (family_path(n, state, PRED, 15.0, 30.0) for n in ("left", "right"))
    step = np.diff(np.vstack([[1.0, 2.0], left]), axis=0)
    assert np.allclose(np.hypot(*step.T), 2.0 / 15, rtol=1e-3)  # same speed
    heading = math.degrees(math.atan2(*(left[-1] - left[-2])[::-1]))
    assert 25 < heading < 30 and left[-1, 1] > 2.0 > right[-1, 1]  # turning left = counter-clockwise
    assert np.allclose(right[:, 1] - 2.0, -(left[:, 1] - 2.0))


@pytest.mark.parametrize("args, message", [
    (["--scene", "nowhere"], "no scene 'nowhere'; scenes: scene0, scene1"),
    (["--scene", "scene1"], "scene 'scene1' has no controlled agent"),
    (["--scene", "scene0", "--at", "99"], "--at 99 s is outside scene 'scene0'"),
    (["--scene", "scene0", "--paths", "keep,zigzag"], "unknown path(s) zigzag"),
    (["--scene", "scene0", "--paths-file", "BAD"], "paths.csv:3: step must be an integer and x, y numbers"),
])
def test_user_mistakes_are_one_line_and_leave_no_output(data, tmp_path, args, message):
    bad = tmp_path / "paths.csv"
    bad.write_text("path,step,x,y\np,1,0,0\np,2,zero,0\n")
    args = [str(bad) if a == "BAD" else a for a in args]
    if "--at" not in args:
        args += ["--at", "8"]
    out = tmp_path / "out"
    r = _run("respond", "--model-dir", str(data / "rrnn"), "--data", str(data / "table"), *args, "--out", str(out))
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not out.exists()


def test_a_response_under_a_millimetre_is_said_in_the_table_json_and_figure(data, monkeypatch):
    """Responses print in millimetres; under 1 mm at every path the summary, the JSON notes and the figure's title
    say that the paths' predictions lie on top of each other (issue 25 item 10)."""
    from trajkit.eval import respond
    from trajkit.eval.respond_figure import response_figure

    r = _response(data, "rrnn")
    largest = max(x["max_shift_m"] for x in respond.summary_rows(r))
    assert bool(r.tiny_note) == (largest < respond.TINY_RESPONSE_M)
    monkeypatch.setattr(respond, "TINY_RESPONSE_M", 10 * largest + 1e-9)  # every response counts as tiny
    r = _response(data, "rrnn")
    assert r.tiny_note.startswith(f"the largest predicted response to any path is {1000 * largest:.3f} mm")
    assert f"note: {r.tiny_note}" in respond.summary_markdown(r) and r.tiny_note in respond.response_json(r)["notes"]
    assert r.tiny_note in response_figure(r, None).axes[0].get_title()
    monkeypatch.setattr(respond, "TINY_RESPONSE_M", largest / 2)
    assert _response(data, "rrnn").tiny_note == ""
    assert _response(data, "ctrv").tiny_note == ""  # CTRV ignores the plan: said by its own line instead


def test_track_top_speed_is_the_robot_of_this_dataset_and_scene():
    """Two datasets may share a scene name: each robot's cap is its own (m/s over consecutive frames)."""
    from trajkit.eval.respond import track_top_speed

    rows = []
    for ds, speed in (("a", 1.0), ("b", 3.0)):
        rows += [{"dataset": ds, "scene": "s", "frame": f, "x": speed * f / 15.0, "y": 0.0, "controlled": True}
                 for f in range(5)]
    rows.append({"dataset": "a", "scene": "s", "frame": 9, "x": 50.0, "y": 0.0, "controlled": True})  # a gap
    df = pd.DataFrame(rows)
    assert track_top_speed(df, "a", "s", 15.0) == pytest.approx(1.0)
    assert track_top_speed(df, "b", "s", 15.0) == pytest.approx(3.0)
    assert track_top_speed(df, "c", "s", 15.0) is None
