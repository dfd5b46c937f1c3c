"""DUT and CITR (the VCI format): real shared clips to canonical tables with the vehicle as the controlled agent,
positions that match the source files, byte-identical reruns, and bad input named by file and line (exit 2, no
output). Generated files of the same format stand in for the bad inputs."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.datasets.vci import VEHICLE_ID_OFFSET
from trajkit.table.schema import read_table
from trajkit.table.windows import load_windows, spec_for_horizon


def _run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in r.output, r.output
    return r


def test_dut_clip_to_table_matches_the_source(dut_root, tmp_path):
    r = _run("run", "dut", "--root", dut_root, "--scenes", "intersection_01", "--out", tmp_path / "a")
    assert r.exit_code == 0, r.output
    t = read_table(tmp_path / "a" / "dut.parquet")
    df = t.df
    assert set(df["agent_type"].astype(str)) == {"pedestrian", "vehicle"}
    assert (df["controlled"] == (df["agent_type"] == "vehicle")).all()
    assert (df.loc[df["controlled"], "agent_id"] >= VEHICLE_ID_OFFSET).all()
    src = pd.read_csv(dut_root / "trajectories_filtered" / "intersection_01_traj_ped_filtered.csv")
    one = src[src["id"] == src["id"].iloc[0]]
    rows = df[(df["agent_id"] == int(one["id"].iloc[0])) & ~df["controlled"]]
    assert len(rows) > 10
    # the 15 Hz rows lie on the source track, at t = source frame / 23.98 (seconds since frame 0)
    np.testing.assert_allclose(rows["x"], np.interp(rows["t"], one["frame"] / 23.98, one["x_est"]), atol=1e-6)
    np.testing.assert_allclose(rows["y"], np.interp(rows["t"], one["frame"] / 23.98, one["y_est"]), atol=1e-6)
    assert t.meta["dataset"] == "dut" and t.meta["reader"]["source_fps"] == 23.98
    assert {s["path"] for s in t.meta["sources"]} == {"trajectories_filtered/intersection_01_traj_ped_filtered.csv",
                                                      "trajectories_filtered/intersection_01_traj_veh_filtered.csv"}
    again = _run("run", "dut", "--root", dut_root, "--scenes", "intersection_01", "--out", tmp_path / "b")
    assert again.exit_code == 0
    assert (tmp_path / "a" / "dut.parquet").read_bytes() == (tmp_path / "b" / "dut.parquet").read_bytes()
    # windows see the vehicle as the robot of the problem
    ws = load_windows(tmp_path / "a", spec_for_horizon(8))
    assert len(ws) > 0 and ws.batch(range(min(64, len(ws)))).has_robot.any()


def test_citr_scenarios_with_and_without_the_cart(citr_root, tmp_path):
    r = _run("run", "citr", "--root", citr_root, "--out", tmp_path / "o",
             "--scenes", "unidirection_no_vehicle_01,front_interaction_01")
    assert r.exit_code == 0, r.output
    df = read_table(tmp_path / "o" / "citr.parquet").df
    by_scene = df.groupby(df["scene"].astype(str))["controlled"].sum()
    assert by_scene["unidirection_no_vehicle_01"] == 0 and by_scene["front_interaction_01"] > 0


def _clip(folder, clip, ped_lines, veh_lines=None):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{clip}_traj_ped_filtered.csv").write_text("\n".join(ped_lines) + "\n")
    if veh_lines is not None:
        (folder / f"{clip}_traj_veh_filtered.csv").write_text("\n".join(veh_lines) + "\n")


PED_HEADER = "id,frame,label,x_est,y_est,vx_est,vy_est"
GOOD = [PED_HEADER] + [f"{i % 2},{1 + i // 2},ped,{0.1 * i},1.0,1.5,0.0" for i in range(200)]


@pytest.mark.parametrize("lines,fragment", [
    ([PED_HEADER.replace("x_est", "x")] + GOOD[1:], ":1: header lacks column(s) ['x_est']"),
    (GOOD[:5] + ["0,9,ped,abc,1.0,1.5,0.0"] + GOOD[6:], ":6: non-numeric x_est 'abc'"),
    (GOOD[:5] + ["0,9,ped,1.0"] + GOOD[6:], ":6: expected 7 fields, got 4"),
    (GOOD + [GOOD[3]], ":202: duplicate row for id 0 frame 2 (first at line 4)"),
    ([""], "empty file"),
])
def test_bad_vci_files_are_named_with_the_line(tmp_path, lines, fragment):
    root = tmp_path / "dut"
    _clip(root / "trajectories_filtered", "intersection_99", lines)
    out = tmp_path / "out"
    r = _run("run", "dut", "--root", root, "--out", out)
    assert r.exit_code == 2, r.output
    assert "intersection_99_traj_ped_filtered.csv" in r.output and fragment in r.output, r.output
    assert not out.exists()


def test_vehicle_columns_are_found_by_header(tmp_path):
    root = tmp_path / "dut"
    veh = ["frame,id,label,psi_est,vel_est,y_est,x_est"] + [f"{f},0,veh,0.0,1.0,2.0,{0.05 * f}" for f in range(1, 90)]
    _clip(root / "trajectories_filtered", "roundabout_77", GOOD, veh)
    r = _run("run", "dut", "--root", root, "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output
    df = read_table(tmp_path / "o" / "dut.parquet").df
    car = df[df["controlled"]]
    assert (car["agent_id"] == VEHICLE_ID_OFFSET).all() and np.allclose(car["y"], 2.0)
    np.testing.assert_allclose(car["x"], 0.05 * car["t"] * 23.98, atol=1e-9)
