"""Any grid rate (tables, windows, models, bench), the controlled-agent choice with several vehicles, and the
leave-one-out protocol."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from helpers_tables import synthetic_table, synthetic_tracks

from trajkit.cli import main
from trajkit.core.errors import TrajkitError
from trajkit.eval.protocols import leave_one_out
from trajkit.models import registry
from trajkit.table.schema import read_table, write_table
from trajkit.table.stages import StageSettings, build_table
from trajkit.table.windows import WindowSpec, build_windows, split_windows


def test_table_at_2_5_hz_keeps_its_rate(tmp_path):
    tab = synthetic_table(grid_hz=2.5, n_agents=4, duration_s=60.0, hz=25.0)
    assert tab.grid_hz == 2.5
    assert np.allclose(tab.df["t"], tab.df["frame"] / 2.5)
    back = read_table(write_table(tab, tmp_path / "a.parquet"))
    assert back.grid_hz == 2.5 and len(back.df) == len(tab.df)
    ws = build_windows([back], WindowSpec(8, 12))
    assert ws.hz == 2.5 and ws.batch([0]).hz == 2.5
    # a 20-step window at 2.5 Hz spans 8 s: consecutive frames are 0.4 s apart
    b = ws.batch([0])
    d = np.linalg.norm(np.diff(b.pos[0, 0].numpy(), axis=0), axis=1)
    assert 0.8 * 0.4 < np.median(d) < 2.0 * 0.4 + 0.1


def test_bad_rates_are_refused():
    with pytest.raises(TrajkitError, match="hz must be"):
        build_table(synthetic_tracks(n_agents=2, duration_s=5.0), StageSettings(hz=0.0))
    a = synthetic_table(grid_hz=15.0, n_agents=3, duration_s=20.0)
    b = synthetic_table(grid_hz=2.5, n_agents=3, duration_s=60.0)
    with pytest.raises(TrajkitError, match="different grid rates"):
        build_windows([a, b], WindowSpec(8, 4))


def test_ctrv_speed_is_in_metres_per_second_at_any_rate():
    """A walker at 1.3 m/s observed for 3.2 s on a 15 Hz and on a 2.5 Hz grid: CTRV (through a batch, which carries
    the rate) puts it at the same place 4.8 s later, 6.24 m on."""
    from trajkit.models.ctrv import CTRV

    ends = []
    for hz in (15.0, 2.5):
        t = np.arange(0.0, 8.0 + 1e-9, 1 / hz)
        tr = pd.DataFrame({"dataset": "d", "scene": "s", "agent_id": 1, "agent_type": "pedestrian",
                           "controlled": False, "t": t, "x": 1.3 * t, "y": 0.0 * t})
        ws = build_windows([build_table(tr, StageSettings(hz=hz))],
                           WindowSpec(int(round(3.2 * hz)), int(round(4.8 * hz)), within_fold=False))
        b = ws.batch([0])
        assert b.hz == hz
        ends.append(CTRV({"window": 8, "min_speed": 0.5})._mean(b)[0][0, 0, -1])
    assert np.allclose(ends, [[1.3 * (3.2 - 1 / 15) + 6.24, 0.0], [1.3 * (3.2 - 0.4) + 6.24, 0.0]], atol=1e-3)


def test_model_trained_at_one_rate_is_refused_at_another(tmp_path):
    from trajkit.eval.evaluation import evaluate_model
    from trajkit.models.ctrv import CTRV

    slow = build_windows([synthetic_table(grid_hz=2.5, n_agents=3, duration_s=80.0)], WindowSpec(8, 12))
    fast = build_windows([synthetic_table(grid_hz=15.0, n_agents=3, duration_s=20.0)], WindowSpec(8, 12))
    s = split_windows(slow)
    m = CTRV()
    m.fit(s.train, s.val)
    assert m.horizon == {"obs_len": 8, "pred_len": 12, "hz": 2.5}
    m.save(tmp_path)
    assert CTRV.load(tmp_path).horizon["hz"] == 2.5
    with pytest.raises(TrajkitError, match="2.5 Hz grid; these windows are at 15 Hz"):
        evaluate_model(m, fast, k=0)


def _two_vehicles() -> pd.DataFrame:
    """One pedestrian walking along y = 0 and two vehicles: one near it (y = 3), one far (y = 30), ids far < near."""
    t = np.arange(0.0, 20.0, 1 / 15)
    rows = [("pedestrian", False, 5, t, 1.0 * t, 0 * t), ("vehicle", True, 1000, t, 1.0 * t, 0 * t + 30.0),
            ("vehicle", True, 2000, t, 1.0 * t, 0 * t + 3.0)]
    return pd.concat([pd.DataFrame({"dataset": "d", "scene": "s", "agent_id": a, "agent_type": ty,
                                    "controlled": c, "t": tt, "x": x, "y": y}) for ty, c, a, tt, x, y in rows])


def test_the_nearest_vehicle_is_the_robot_and_the_others_are_neighbours():
    tab = build_table(_two_vehicles(), StageSettings())
    ws = build_windows([tab], WindowSpec(12, 8))
    b = ws.batch(np.arange(len(ws)))
    assert b.has_robot.all()
    assert np.allclose(b.robot_pos[:, :, 1].numpy(), 3.0, atol=1e-4)  # the near one, though its id is higher
    from trajkit.table.batch import TYPE_INDEX

    far = b.types == TYPE_INDEX["vehicle"]
    assert far.sum(dim=1).eq(1).all()  # the far vehicle is an agent of the window ...
    assert not (b.target & far).any()  # ... and never a prediction target
    assert b.target.sum(dim=1).eq(1).all()  # the pedestrian is


def _loo_tables() -> list:
    parts = []
    for i, scene in enumerate(["seq_eth", "seq_hotel", "zara03"]):
        tr = synthetic_tracks(n_agents=3, duration_s=80.0, seed=i, dataset="eth_ucy", hz=2.5)
        tr["scene"] = scene
        tr["x"] += 100.0 * i  # scenes far apart, so statistics tell them apart
        parts.append(tr)
    return [build_table(pd.concat(parts, ignore_index=True), StageSettings(hz=2.5))]


def test_leave_one_out_holds_out_whole_scenes_and_refits_statistics():
    ws = build_windows(_loo_tables(), WindowSpec(8, 12, within_fold=False))
    folds = leave_one_out(ws)
    assert [f.name for f in folds] == ["ETH", "HOTEL"]  # zara03 is train-only
    names = np.asarray(ws.rows.scene_names)
    for f in folds:
        held = set(f.scenes)
        assert set(names[f.splits.test.scene]) == held
        assert not held & set(names[f.splits.train.scene]) and not held & set(names[f.splits.val.scene])
        assert len(f.splits.test) == int(np.isin(names[ws.scene], list(held)).sum())  # every window of the group
        train_xy = ws.rows.xy[np.isin(ws.rows.scene, np.unique(f.splits.train.scene))]
        assert np.allclose(f.splits.train.mean, train_xy.mean(axis=0), atol=1e-3)


def test_bench_leave_one_out_at_2_5_hz(tmp_path):
    (tmp_path / "data").mkdir()
    write_table(_loo_tables()[0], tmp_path / "data" / "eth_ucy.parquet")
    r = CliRunner().invoke(main, ["bench", "--data", str(tmp_path / "data"), "--models", "ctrv,red", "--quick",
                                  "--protocol", "leave-one-out", "--obs", "8", "--pred", "12",
                                  "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert "Leave-one-out, 8 -> 12 steps at 2.5 Hz" in r.output
    assert "Linear (Social GAN, published) | 1.33 / 2.94" in r.output
    rep = json.loads((tmp_path / "b" / "table1.json").read_text())
    assert rep["grid_hz"] == 2.5 and rep["protocol"] == "leave-one-out"
    assert {r_["dataset"] for r_ in rep["results"]} == {"ETH", "HOTEL"}
    assert rep["folds"] == {"ETH": ["seq_eth"], "HOTEL": ["seq_hotel"]}
    # a horizon outside the paper's needs --obs; a protocol without groups is an error
    r = CliRunner().invoke(main, ["bench", "--data", str(tmp_path / "data"), "--models", "ctrv", "--pred", "5",
                                  "--out", str(tmp_path / "c")])
    assert r.exit_code == 2 and "not one of the paper's" in r.output


def test_ablation_variant_is_rrnn_vel_with_the_robot_zeroed():
    base = registry.load_config("rrnn_vel")
    var = registry.load_config("rrnn_vel_norobot")
    assert var["model"] == {**base["model"], "zero_robot": True}
    assert var["train"] == base["train"] and var["quick"] == base["quick"]


@pytest.mark.parametrize("name", ["rrnn_vel", "slstm", "red"])
def test_crowded_batches_train_in_passes_with_the_whole_batch_gradient(name):
    """Windows of 3 and of 12 agents in one batch: split into passes (max_edges tiny), one training step gives the
    same weights and loss as the batch in one pass."""
    import torch

    from trajkit.models.training import TrainConfig

    small = synthetic_table(n_agents=3, duration_s=20.0, seed=1)
    big = synthetic_table(n_agents=12, duration_s=20.0, seed=2, dataset="other")
    ws = build_windows([small, big], WindowSpec(12, 8))
    s = split_windows(ws)
    train = s.train.subset(np.r_[np.flatnonzero(s.train.n_agents == 3)[:6], np.flatnonzero(s.train.n_agents == 12)[:6]])
    out = []
    for max_edges in (10**9, 150):
        m = registry.get(name)()
        h = m.fit(train, s.val.limit(8), TrainConfig(epochs=1, batch_size=12, max_edges=max_edges, seed=0))
        out.append((h[0]["train_loss"], {k: v.clone() for k, v in m.net.state_dict().items()}))
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-5, abs=1e-6)
    for k, v in out[0][1].items():
        assert torch.allclose(v, out[1][1][k], rtol=1e-4, atol=1e-6), k


def test_folds_by_scene_keep_short_clips_whole():
    """Ten clips of 6 s: cut by time, no clip holds a 52-step window in one fold; dealt as whole scenes, every
    window lies in one clip, test and validation are whole clips (folds 4 and 3), and no clip is in two splits."""
    parts = []
    for i in range(10):
        tr = synthetic_tracks(n_agents=3, duration_s=6.0, seed=i)
        tr["scene"] = f"clip{i:02d}"
        parts.append(tr)
    tracks = pd.concat(parts, ignore_index=True)
    with pytest.raises(TrajkitError, match="no windows"):
        build_windows([build_table(tracks, StageSettings())], WindowSpec(32, 20))
    tab = build_table(tracks, StageSettings(folds="scenes"))
    assert tab.meta["folds"] == "scenes"
    assert tab.df.groupby("scene", observed=True)["fold"].nunique().eq(1).all()
    assert tab.df.groupby("scene", observed=True)["fold"].first().tolist() == [i % 5 for i in range(10)]
    s = split_windows(build_windows([tab], WindowSpec(32, 20)))
    names = np.asarray(s.train.rows.scene_names)
    test, val, train = (set(names[x.scene]) for x in (s.test, s.val, s.train))
    assert test == {"clip04", "clip09"} and val == {"clip03", "clip08"}
    assert train and not (train & val) and not (train & test)
    one = build_table(parts[0], StageSettings(folds="scenes"))  # one clip cannot fill five folds: cut by time
    assert "folds" not in one.meta and "cut by time" in one.meta["folds_note"]
    assert sorted(one.df["fold"].unique()) == [0, 1, 2, 3, 4]
    with pytest.raises(TrajkitError, match="folds must be one of"):
        build_table(parts[0], StageSettings(folds="random"))


def _cli(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_real_eth_ucy_table_at_2_5_hz_through_leave_one_out(eth_ucy_root, tmp_path):
    """The shared ETH/UCY files -> a 2.5 Hz table -> windows -> training -> the leave-one-out bench (CTRV, RED)."""
    r = _cli("run", "eth_ucy", "--root", eth_ucy_root, "--scenes", "seq_hotel,zara02,zara03", "--out", tmp_path / "t")
    assert r.exit_code == 0, r.output
    tab = read_table(tmp_path / "t" / "eth_ucy.parquet")
    assert tab.grid_hz == 2.5
    r = _cli("bench", "--data", tmp_path / "t", "--models", "ctrv,red", "--quick", "--protocol", "leave-one-out",
             "--obs", "8", "--pred", "12", "--out", tmp_path / "b")
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "b" / "table1.json").read_text())
    assert rep["grid_hz"] == 2.5 and rep["folds"] == {"HOTEL": ["seq_hotel"], "ZARA2": ["zara02"]}
    ade = {(x["model"], x["dataset"]): x["ade"] for x in rep["results"]}
    # at 2.5 Hz a 4.8 s forecast is off by decimetres, not by the centimetres of a 15 Hz step (a rate mix-up)
    assert all(0.1 < v < 3.0 for v in ade.values()), ade


def test_real_dut_table_at_15_hz_through_the_bench_with_close_range(dut_root, tmp_path):
    """The shared DUT clips -> 15 Hz table -> windows -> training -> bench, with the within-5 m and 2 m rows."""
    r = _cli("run", "dut", "--root", dut_root, "--out", tmp_path / "t")
    assert r.exit_code == 0, r.output
    r = _cli("bench", "--data", tmp_path / "t", "--models", "ctrv,red", "--quick", "--horizons", "12", "--k", "0",
             "--epochs", "1", "--max-train-windows", "128", "--out", tmp_path / "b")  # (RED: a small real training)
    assert r.exit_code == 0, r.output
    assert "within 5 m" in r.output and "within 2 m" in r.output
    rep = json.loads((tmp_path / "b" / "table1.json").read_text())
    groups = {x["group"]: x["agents"] for x in rep["results"] if x["model"] == "ctrv"}
    assert groups["all"] > groups["within 5 m"] > groups["within 2 m"] > 0
