"""ETH/UCY: the UCY splines land in the benchmark's world frame (students001.txt, crowds_zara03.txt to a few
millimetres), the ETH annotations are the 2.5 Hz rows themselves, the whole pipeline gives a valid table
byte-identical on rerun, and bad input (generated files of the same formats) is named by file and line with exit 2
and no output."""

from __future__ import annotations

import importlib.util
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.table.schema import read_table

ROOT = Path(__file__).resolve().parents[1]


def _run(*args):
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in r.output, r.output
    return r


def _table(root, out, scenes):
    r = _run("run", "eth_ucy", "--root", root, "--out", out, "--scenes", scenes)
    assert r.exit_code == 0, r.output
    return read_table(Path(out) / "eth_ucy.parquet")


def test_ucy_matches_the_benchmark_world_files(eth_ucy_root, tmp_path):
    t = _table(eth_ucy_root, tmp_path / "o", "students01,zara03")
    df = t.df
    # students01: the benchmark keeps the spline order as its ids; frames are every 10th video frame (k = frame / 10)
    ref = np.loadtxt(eth_ucy_root / "ucy" / "students01" / "students001.txt")
    s = df[df["scene"] == "students01"]
    r = pd.DataFrame({"frame": ref[:, 0].astype(int) // 10, "agent_id": ref[:, 1].astype(int), "rx": ref[:, 2],
                      "ry": ref[:, 3]})
    hit = r.merge(s[["frame", "agent_id", "x", "y"]], on=["frame", "agent_id"])
    assert len(hit) >= 0.98 * len(ref)  # the rest: the benchmark extrapolates up to 5 frames beyond a spline's ends
    err = np.hypot(hit["x"] - hit["rx"], hit["y"] - hit["ry"])
    assert err.max() < 0.01, err.max()
    # zara03: the reference cuts people into 8 s pieces with new ids: each piece is matched to its nearest person
    ref = np.loadtxt(eth_ucy_root / "ucy" / "zara03" / "crowds_zara03.txt")
    z = df[df["scene"] == "zara03"]
    by_frame = {k: g for k, g in z.groupby("frame")}
    matched = worst = 0.0
    for i in np.unique(ref[:, 1]):
        r = ref[ref[:, 1] == i]
        cands: dict[int, list[float]] = {}
        for f, _, x, y in r:
            g = by_frame.get(int(f) // 10)
            if g is not None:
                for a, d in zip(g["agent_id"], np.hypot(g["x"] - x, g["y"] - y), strict=True):
                    cands.setdefault(int(a), []).append(float(d))
        best = min((d for d in cands.values() if len(d) >= len(r) / 2), key=np.mean)
        matched += len(best)
        worst = max(worst, max(best))
    assert matched >= 0.98 * len(ref) and worst < 0.01, (matched, worst)
    rec = t.meta["transforms"]["zara03"]
    assert rec["provenance"]["fitted_from"] == ["ucy/zara03/annotation.vsp", "ucy/zara03/crowds_zara03.txt"]
    assert t.meta["reader"]["scenes"]["students01"]["splines"] == 415


def test_eth_rows_are_the_annotations_on_the_04_s_grid(eth_ucy_root, tmp_path):
    t = _table(eth_ucy_root, tmp_path / "o", "seq_eth,seq_hotel")
    df = t.df
    assert t.grid_hz == 2.5
    np.testing.assert_allclose(df["t"], df["frame"] / 2.5, rtol=0, atol=1e-12)
    for scene, step in (("seq_eth", 6), ("seq_hotel", 10)):
        info = t.meta["reader"]["scenes"][scene]
        assert info["frame_step"] == step and info["fps"] == step / 0.4 and info["max_shift_s"] <= 0.2
        src = np.loadtxt(eth_ucy_root / "eth" / scene / "obsmat.txt")
        s = df[df["scene"] == scene]
        assert len(s) == len(src)  # every annotation is one row, nothing interpolated in between
        got = {(int(f), int(a)): (x, y) for f, a, x, y in zip(s["frame"], s["agent_id"], s["x"], s["y"], strict=True)}
        k = (src[:, 0].astype(int) + step // 2) // step  # the annotation's 0.4 s slot
        assert np.abs(k * 0.4 - src[:, 0] * 0.4 / step).max() <= 0.2 + 1e-9
        xy = np.array([got[(int(kk), int(i))] for kk, i in zip(k, src[:, 1], strict=True)])
        np.testing.assert_allclose(xy, src[:, [2, 4]], rtol=0, atol=1e-12)  # x = pos_x, y = pos_y
    assert t.meta["reader"]["scenes"]["seq_hotel"]["frame_phases"] == [1]


def test_whole_pipeline_is_valid_and_byte_identical(eth_ucy_root, tmp_path):
    r = _run("run", "eth_ucy", "--root", eth_ucy_root, "--out", tmp_path / "a")
    assert r.exit_code == 0, r.output
    t = read_table(tmp_path / "a" / "eth_ucy.parquet")
    assert set(t.meta["rows_by_scene"]) == {"seq_eth", "seq_hotel", "students01", "zara02", "zara03"}
    assert set(t.df["agent_type"].astype(str)) == {"pedestrian"} and not t.df["controlled"].any()
    assert "zara03" in t.meta["transforms"]["zara02"]["provenance"]["note"]
    paths = {s["scene"]: s["path"] for s in t.meta["sources"]}
    assert paths["zara03"] == "ucy/zara03/annotation.vsp"  # the raw splines, not the benchmark's resampling
    assert all(len(s["sha256"]) == 64 for s in t.meta["sources"])
    again = _run("run", "eth_ucy", "--root", eth_ucy_root, "--out", tmp_path / "b")
    assert again.exit_code == 0
    assert (tmp_path / "a" / "eth_ucy.parquet").read_bytes() == (tmp_path / "b" / "eth_ucy.parquet").read_bytes()


def test_fit_script_regenerates_the_spec_matrix(eth_ucy_root):
    spec = importlib.util.spec_from_file_location("fit_ucy", ROOT / "bench" / "fit_ucy_transform.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fit_ucy"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    fit = mod.fit_scene(eth_ucy_root, "zara03", "crowds_zara03.txt")
    toml = tomllib.loads((ROOT / "pipelines" / "eth_ucy.toml").read_text())
    np.testing.assert_allclose(fit.matrix, toml["transform"]["overrides"]["zara03"]["matrix"], rtol=1e-8, atol=1e-12)
    assert fit.rms_m < 0.005


def test_fast_and_line_by_line_parses_agree(eth_ucy_root):
    from trajkit.datasets import eth_ucy, ucy_vsp

    raw = (eth_ucy_root / "ucy" / "zara03" / "annotation.vsp").read_bytes()
    fast, slow = ucy_vsp._fast(raw, "zara03"), ucy_vsp._slow(raw, "zara03")
    assert fast is not None and fast.obstacles is None and slow.obstacles is None  # no shared file has obstacles
    for f in ("spline", "u", "v", "frame"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(slow, f))
    # the real splines followed by a static map (as in the UNIV files): the same splines, both parses agree
    walls = raw + ("\r\n".join(OBSTACLES) + "\r\n").encode()
    fast_w, slow_w = ucy_vsp._fast(walls, "zara03"), ucy_vsp._slow(walls, "zara03")
    assert fast_w is not None and fast_w.lines == slow_w.lines == slow.lines + len(OBSTACLES)
    for f in ("spline", "u", "v", "frame"):
        np.testing.assert_array_equal(getattr(fast_w, f), getattr(slow, f))
        np.testing.assert_array_equal(getattr(slow_w, f), getattr(slow, f))
    assert fast_w.obstacles.first_line == slow_w.obstacles.first_line == raw.count(b"\n") + 1
    np.testing.assert_array_equal(fast_w.obstacles.segments, slow_w.obstacles.segments)
    raw = (eth_ucy_root / "eth" / "seq_hotel" / "obsmat.txt").read_bytes()
    fast_rows = eth_ucy.read_numeric(raw, "o", eth_ucy.OBSMAT)
    np.testing.assert_array_equal(fast_rows, eth_ucy._scan(raw, "o", eth_ucy.OBSMAT)[0])


def _dense_then_resampled(sp, hz):
    from trajkit.datasets import ucy_vsp
    from trajkit.table.resampling import resample_arrays

    ids, frame, u, v = ucy_vsp.densify(sp)
    key, k, vals, _, _ = resample_arrays(ids, frame / 25.0, np.c_[u, v], hz=hz, max_gap_s=1.0)
    return key, k, vals


@pytest.mark.parametrize("hz", [2.5, 15.0, 7.0])
def test_splines_sampled_at_the_grid_equal_densified_then_resampled(eth_ucy_root, hz):
    """The reader samples splines at the grid's points only: the same rows as every video frame resampled."""
    from trajkit.datasets import ucy_vsp

    for raw in ((eth_ucy_root / "ucy" / "zara03" / "annotation.vsp").read_bytes(),
                ("\n".join(VSP) + "\n").encode()):
        sp = ucy_vsp.parse_vsp(raw, "x.vsp")
        key, k, vals = _dense_then_resampled(sp, hz)
        ids, k2, u2, v2 = ucy_vsp.sample_grid(sp, 25.0 / hz)
        np.testing.assert_array_equal(ids, key)
        np.testing.assert_array_equal(k2, k)
        np.testing.assert_allclose(np.c_[u2, v2], vals, rtol=0, atol=1e-9)


def test_a_grid_coarser_than_max_gap_samples_every_video_frame(tmp_path):
    """At 0.5 Hz with max_gap_s 1 s, a spline sampled at the grid's points (2 s apart) would be cut at every one:
    the reader then gives every video frame and the stages resample. Same rows as sampling at the grid."""
    root = tmp_path / "eu"
    _write(root / "ucy" / "zara77" / "annotation.vsp", VSP)
    text = (ROOT / "pipelines" / "eth_ucy.toml").read_text().replace("hz = 2.5 ", "hz = 0.5 ")
    tables = []
    for gap in ("1.0", "3.0"):
        (tmp_path / "slow.toml").write_text(text.replace("max_gap_s = 1.0 ", f"max_gap_s = {gap} "))
        r = _run("run", tmp_path / "slow.toml", "--root", root, "--out", tmp_path / gap)
        assert r.exit_code == 0, r.output
        tables.append(read_table(tmp_path / gap / "eth_ucy.parquet"))
    dense, grid = (t.meta["reader"]["scenes"]["zara77"] for t in tables)
    assert dense["sampled"] == "at every video frame" and dense["samples"] == 61 + 41 + 21
    assert grid["sampled"].startswith("at the 0.5 Hz grid") and grid["samples"] == 3
    for c in ("agent_id", "frame"):
        np.testing.assert_array_equal(tables[0].df[c], tables[1].df[c])
    np.testing.assert_allclose(tables[0].df[["x", "y"]], tables[1].df[["x", "y"]], rtol=0, atol=1e-12)
    assert list(tables[0].df["frame"]) == [0, 1, 1]  # spline 1 at video frames 0 and 50, spline 2 at 50


# --- generated files ----------------------------------------------------------------------------------------------

VSP = ["3 - the number of splines",
       "3 - Num of control points",
       "-100.0 20.0 0 90.0 - (2D point, m_id)", "0.0 25.0 30 90.0 - (2D point, m_id)",
       "100.0 30.0 60 90.0 - (2D point, m_id)",
       "2 - Num of control points",
       "50.0 -40.0 10 0.0 - (2D point, m_id)", "-50.0 -40.0 50 0.0 - (2D point, m_id)",
       "2 - Num of control points",
       "0.0 0.0 20 0.0 - (2D point, m_id)", "10.0 0.0 40 0.0 - (2D point, m_id)"]
OBSTACLES = ["2 - number of line obstacles",  # the static map some files (UNIV) hold after their splines
             "-360.0 -100.0 360.0 -100.0 0 - left(x,y) right(x,y), type",
             "-200.0 150.0 -200.0 288.0 1 - left(x,y) right(x,y), type",
             "1 - number of cylinder obstacles",
             "120.0 -60.0 - (center)", "15.0 0 7 - (radius, type, id)", "0 1000 - (start and end time)"]


def _obsmat(n=12):
    return [f"   {780 + 6 * (i // 2):.7e}   {1 + i % 2:.7e}   {0.5 * i:.7e}   0.0000000e+00   {1.0:.7e}   "
            f"{1.0:.7e}   0.0000000e+00   {0.0:.7e}" for i in range(n)]


def _write(path, lines):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\r\n".join(lines) + "\r\n")
    return path


def test_generated_scenes_of_each_format(tmp_path):
    root = tmp_path / "eu"
    _write(root / "ucy" / "zara77" / "annotation.vsp", VSP)
    _write(root / "eth" / "seq_x" / "obsmat.txt", _obsmat())
    _write(root / "ucy" / "crowds77" / "crowds_77.txt", [f"{10 * i}\t{1}\t{0.1 * i}\t2.0" for i in range(20)])
    r = _run("run", "eth_ucy", "--root", root, "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output
    t = read_table(tmp_path / "o" / "eth_ucy.parquet")
    df = t.df
    one = df[(df["scene"] == "zara77") & (df["agent_id"] == 1)]
    assert list(one["frame"]) == [0, 1, 2, 3, 4, 5, 6]  # video frames 0 .. 60, every 10th
    m = np.array(t.meta["transforms"]["zara77"]["matrix"])  # the spec's default (zara03) transform
    np.testing.assert_allclose(one["x"].iloc[3], m[0, 0] * 0.0 + m[0, 1] * 25.0 + m[0, 2], atol=1e-9)
    txt = df[df["scene"] == "crowds77"]  # world .txt: t = frame / 25
    np.testing.assert_allclose(txt["x"], 0.1 * txt["t"] * 25 / 10, atol=1e-12)
    assert t.meta["reader"]["scenes"]["seq_x"]["frame_step_from"] == "data"


def test_static_obstacles_after_the_splines_become_the_scenes_static_map(tmp_path):
    """A vsp file with walls and cylinders after its splines: the same tracks as without them, and the obstacles
    in world metres in the metadata's static_map (through the scene's transform; radius by the metres per pixel);
    a file without them records no static map."""
    from trajkit.datasets import ucy_vsp

    tables = []
    for name, lines in (("plain", VSP), ("walls", VSP + OBSTACLES)):
        root = tmp_path / name
        _write(root / "ucy" / "univ77" / "annotation.vsp", lines)
        r = _run("run", "eth_ucy", "--root", root, "--out", tmp_path / f"o_{name}")
        assert r.exit_code == 0, r.output
        tables.append(read_table(tmp_path / f"o_{name}" / "eth_ucy.parquet"))
    plain, walls = tables
    assert "static map of 2 lines and 1 cylinders" in r.output, r.output
    pd.testing.assert_frame_equal(plain.df, walls.df)
    assert "static_map" not in plain.meta
    smap = walls.meta["static_map"]["univ77"]
    m = np.array(walls.meta["transforms"]["univ77"]["matrix"])  # affine: world = m @ [u, v, 1]

    def world(u, v):
        return list(m[:2, :2] @ [u, v] + m[:2, 2])

    a, b = smap["lines"]
    np.testing.assert_allclose([a["x1"], a["y1"], a["x2"], a["y2"]], world(-360, -100) + world(360, -100),
                               atol=1e-12)
    np.testing.assert_allclose([b["x1"], b["y1"], b["x2"], b["y2"]], world(-200, 150) + world(-200, 288),
                               atol=1e-12)
    assert (a["type"], b["type"]) == (0, 1)
    (c,) = smap["cylinders"]
    np.testing.assert_allclose([c["x"], c["y"]], world(120, -60), atol=1e-12)
    np.testing.assert_allclose(c["radius"], 15.0 * np.sqrt(abs(np.linalg.det(m[:2, :2]))), rtol=1e-12)
    assert (c["type"], c["id"], c["start"], c["end"]) == (0, 7, 0.0, 1000.0)
    assert smap["file_lines"] == [12, 18]
    info = walls.meta["reader"]["scenes"]["univ77"]
    assert (info["line_obstacles"], info["cylinder_obstacles"], info["lines"]) == (2, 1, 18)
    # the fast parse (obstacles found by their comment) and the line scan agree; comments are optional
    raw = ("\n".join(VSP + OBSTACLES) + "\n").encode()
    bare = ("\n".join(line.split(" - ")[0] for line in VSP + OBSTACLES) + "\n").encode()
    fast, slow, scan = ucy_vsp._fast(raw, "u"), ucy_vsp._slow(raw, "u"), ucy_vsp.parse_vsp(bare, "u")
    assert fast is not None and ucy_vsp._fast(bare, "u") is None
    for got in (fast, scan):
        for f in ("segments", "segment_type", "centre", "radius", "cylinder_type", "cylinder_id", "time"):
            np.testing.assert_array_equal(getattr(got.obstacles, f), getattr(slow.obstacles, f))
        np.testing.assert_array_equal(got.u, slow.u)
    empty = ucy_vsp.parse_vsp(("\n".join(VSP + ["0 - number of line obstacles",
                                                 "0 - number of cylinder obstacles"]) + "\n").encode(), "e")
    assert empty.obstacles is not None and empty.obstacles.segments.shape == (0, 4) and len(empty.obstacles.radius) == 0


def test_scale_at_is_the_jacobians_area_scale():
    """A homography's metres per pixel at a point: sqrt|det J|, against finite differences."""
    from trajkit.datasets.geometry import from_matrix

    t = from_matrix([[0.02, 0.001, 7.5], [0.0005, 0.024, 6.8], [1e-4, -2e-4, 1.0]], "h")
    u, v, e = np.array([120.0, -300.0]), np.array([-60.0, 200.0]), 1e-4
    jx = (np.stack(t.apply(u + e, v)) - np.stack(t.apply(u - e, v))) / (2 * e)
    jy = (np.stack(t.apply(u, v + e)) - np.stack(t.apply(u, v - e))) / (2 * e)
    np.testing.assert_allclose(t.scale_at(u, v), np.sqrt(np.abs(jx[0] * jy[1] - jx[1] * jy[0])), rtol=1e-7)


@pytest.mark.parametrize("folder,name,lines,fragment", [
    ("ucy/zara77", "annotation.vsp", VSP[:5] + ["3 - Num of control points"] + VSP[6:],
     "annotation.vsp:6: spline 2 declares 3 control points, but only 2 follow"),
    ("ucy/zara77", "annotation.vsp", VSP[:1] + ["2 - Num of control points"] + VSP[2:],
     "annotation.vsp:2: spline 1 declares 2 control points, but more follow (line 5 is a control point"),
    ("ucy/zara77", "annotation.vsp", VSP[:3] + ["abc 25.0 30 90.0 - (2D point, m_id)"] + VSP[4:],
     "annotation.vsp:4: non-numeric x 'abc'"),
    ("ucy/zara77", "annotation.vsp", ["4 - the number of splines"] + VSP[1:],
     "annotation.vsp:1: declares 4 splines, the file holds 3"),
    ("ucy/zara77", "annotation.vsp", VSP[:3] + ["0.0 25.0 0 90.0"] + VSP[4:],
     "annotation.vsp:4: frame 0 does not follow the previous control point's frame 0 of spline 1"),
    ("ucy/zara77", "annotation.vsp", VSP + ["1 - Num of control points", "1.0 2.0 70 0.0"],
     "annotation.vsp:12: more splines than the 3 the first line (line 1) declares"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES[:2],
     "annotation.vsp:12: declares 2 line obstacles, but only 1 follow (the file ends)"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES[:2] + OBSTACLES[3:],
     "annotation.vsp:12: declares 2 line obstacles, but only 1 follow (line 14 is a count)"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES[:3],
     "annotation.vsp:12: the file ends after the 2 line obstacles this line declares: the number of cylinder "
     "obstacles is due next"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES[:6],
     "annotation.vsp:15: declares 1 cylinder obstacles, but the file ends in cylinder 1, where its (start and end "
     "time) line is due"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES[:5] + ["15.0 0 - (radius, type, id)"] + OBSTACLES[6:],
     "annotation.vsp:17: expected the (radius, type, id) line of cylinder 1 of 1 (line 15): 3 fields (radius type "
     "id), got 2"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES[:2] + ["-200.0 150.0 -200.0 x 1"] + OBSTACLES[3:],
     "annotation.vsp:14: non-numeric y2 'x'"),
    ("ucy/zara77", "annotation.vsp", VSP + OBSTACLES + ["0 - number of cylinder obstacles"],
     "annotation.vsp:19: more lines after the 1 cylinder obstacles that line 15 declares"),
    ("eth/seq_x", "obsmat.txt", _obsmat()[:2] + ["780 3 1.0 0.0 2.0"] + _obsmat()[2:],
     "obsmat.txt:3: expected 8 fields (frame id pos_x pos_z pos_y v_x v_z v_y), got 5"),
    ("eth/seq_x", "obsmat.txt", _obsmat() + [_obsmat()[3]], "obsmat.txt:13: duplicate row for id 2 frame 786 "
                                                             "(first at line 4)"),
    ("eth/seq_x", "obsmat.txt", _obsmat() + ["   8.0000000e+02   1.0 0 0 0 0 0 0"],
     "obsmat.txt:13: id 1: frame 800 is 2 frames after its annotation at line 7, not a multiple of the step"),
    ("ucy/crowds77", "crowds_77.txt", ["0 1 0.0 1.0", "10 1 x 1.0"], "crowds_77.txt:2: non-numeric x 'x'"),
    ("eth/seq_x", "obsmat.txt", _obsmat() + [f"   {f:.7e}   3.0 1.0 0 2.0 0 0 0" for f in (783, 789, 795)],
     "obsmat.txt: annotations on frame phase 0 (frames 780-810) and phase 3 (frames 783-795) overlap in time"),
])
def test_bad_files_are_named_with_the_line(tmp_path, folder, name, lines, fragment):
    root = tmp_path / "eu"
    _write(root / folder / name, lines)
    out = tmp_path / "out"
    r = _run("run", "eth_ucy", "--root", root, "--out", out)
    assert r.exit_code == 2, r.output
    assert fragment in r.output, r.output
    assert not out.exists()


def test_unknown_scene_and_unusable_folders(tmp_path):
    root = tmp_path / "eu"
    _write(root / "ucy" / "zara77" / "annotation.vsp", VSP)
    r = _run("run", "eth_ucy", "--root", root, "--out", tmp_path / "o", "--scenes", "zara77,zara09")
    assert r.exit_code == 2 and "missing" in r.output and "zara09" in r.output, r.output
    r = _run("run", "eth_ucy", "--root", root, "--out", tmp_path / "o", "--scenes", "../zara77")
    assert r.exit_code == 2 and "not a scene folder's name" in r.output, r.output
    _write(root / "ucy" / "two" / "a.txt", ["0 1 0 0"])
    _write(root / "ucy" / "two" / "b.txt", ["0 1 0 0"])
    r = _run("run", "eth_ucy", "--root", root, "--out", tmp_path / "o")
    assert r.exit_code == 2 and "several world-coordinate .txt files (a.txt, b.txt)" in r.output, r.output
    assert not (tmp_path / "o").exists()


def test_spec_transforms_homography_and_none(tmp_path):
    root = tmp_path / "eu"
    _write(root / "ucy" / "zara77" / "annotation.vsp", VSP)
    text = (ROOT / "pipelines" / "eth_ucy.toml").read_text()
    head = text[: text.index("[transform]")]
    tail = text[text.index("[stages]"):]
    h = [[0.02, 0.001, 7.5], [0.0005, 0.024, 6.8], [1e-4, -2e-4, 1.0]]
    (tmp_path / "h.toml").write_text(head + f'[transform]\nmethod = "matrix"\nmatrix = {h}\n\n' + tail)
    r = _run("run", tmp_path / "h.toml", "--root", root, "--out", tmp_path / "o")
    assert r.exit_code == 0, r.output
    df = read_table(tmp_path / "o" / "eth_ucy.parquet").df
    one = df[df["agent_id"] == 1]
    # a homography maps the linearly moving pixel point (interpolated in pixels, as the format says)
    u, v = np.interp(one["frame"] * 10, [0, 30, 60], [-100.0, 0.0, 100.0]), np.interp(one["frame"] * 10,
                                                                                        [0, 30, 60], [20, 25, 30])
    w = np.c_[u, v, np.ones(len(u))] @ np.array(h).T
    np.testing.assert_allclose(one["x"], w[:, 0] / w[:, 2], atol=1e-9)
    np.testing.assert_allclose(one["y"], w[:, 1] / w[:, 2], atol=1e-9)
    (tmp_path / "none.toml").write_text(head + tail)
    r = _run("run", tmp_path / "none.toml", "--root", root, "--out", tmp_path / "p")
    assert r.exit_code == 2 and "zara77 are in pixels, and the spec has no [transform]" in r.output, r.output
