"""The SDD pipeline end to end, on generated SDD-format files and on the real shared SDD videos."""


import numpy as np
import pandas as pd
import pytest

from trajkit.core import resources
from trajkit.datasets.pipeline import run_pipeline
from trajkit.datasets.samples import write_synthetic_sdd
from trajkit.datasets.sdd import read_sdd_annotations, sdd_video_path
from trajkit.table.schema import read_table

SPEC = resources.packaged("pipelines", "sdd")


def spec_with(tmp_path, fps=29.97, extra=""):
    text = SPEC.read_text().replace("source_fps = 29.97", f"source_fps = {fps}") + extra
    p = tmp_path / "spec.toml"
    p.write_text(text)
    return p


def _annotation_centres(root, video):
    a = read_sdd_annotations(sdd_video_path(root, video))
    return pd.DataFrame({"agent_id": a.track_id, "src_frame": a.frame, "u": a.u, "v": a.v,
                         "agent_type": a.agent_type})


def check_displacements_match_annotations(table, root, video, scale):
    """At 30 fps, 15 Hz frame k is annotation frame 2k: grid displacements equal pixel displacements x scale."""
    df = table.df[table.df["scene"] == video]
    ann = _annotation_centres(root, video)
    ann = ann[ann["src_frame"] % 2 == 0].assign(frame=lambda d: d["src_frame"] // 2)
    m = df.merge(ann, on=["agent_id", "frame"], how="left", validate="one_to_one")
    assert m["u"].notna().all()
    d = m.sort_values(["agent_id", "frame"]).groupby("agent_id")
    cont = d["frame"].diff() == 1
    dx, dy = d["x"].diff()[cont], d["y"].diff()[cont]
    du, dv = d["u"].diff()[cont], d["v"].diff()[cont]
    assert len(dx) > 100
    np.testing.assert_allclose(dx, du * scale, atol=1e-9)
    np.testing.assert_allclose(dy, -dv * scale, atol=1e-9)


def test_generated_sdd_end_to_end(tmp_path):
    root = write_synthetic_sdd(tmp_path / "sdd", {"hyang_7": 0.035, "quad_0": 0.045})
    out = run_pipeline(spec_with(tmp_path, fps=30), root, tmp_path / "out", scenes=["hyang_7", "quad_0"])
    table = read_table(out)
    assert out.name == "sdd.parquet"
    assert set(table.df["scene"]) == {"hyang_7", "quad_0"}
    assert set(table.df["agent_type"].astype(str)) <= {"pedestrian", "biker", "skater"}
    check_displacements_match_annotations(table, root, "hyang_7", 0.035)
    check_displacements_match_annotations(table, root, "quad_0", 0.045)
    m = table.meta
    assert m["transforms"]["hyang_7"]["method"] == "landmark_distances"
    assert m["transforms"]["hyang_7"]["spread_rel"] == pytest.approx(0.01, rel=1e-6)
    assert m["transforms"]["hyang_7"]["estimate"] is False
    assert len(m["sources"]) == 2 and all(len(s["sha256"]) == 64 for s in m["sources"])
    assert m["dropped"]["lost_rows"] == 5 * 13 * 2  # 5 lost frames per track
    # the cart (frames 300-360) removes every 15 Hz step in which it is visible
    assert m["dropped"]["frames_with_excluded_types"] == 2 * 31
    assert set(range(150, 181)).isdisjoint(table.df.loc[table.df["scene"] == "hyang_7", "frame"])
    assert m["pipeline"]["spec"]["stages"]["exclude_types"] == ["car", "bus", "cart"]


def test_rerun_is_byte_identical_and_test_fold_is_not_fitted(tmp_path):
    root = write_synthetic_sdd(tmp_path / "sdd", {"hyang_7": 0.035})
    spec = spec_with(tmp_path)
    a = run_pipeline(spec, root, tmp_path / "a", scenes=["hyang_7"]).read_bytes()
    b = run_pipeline(spec, root, tmp_path / "b", scenes=["hyang_7"]).read_bytes()
    assert a == b
    t = read_table(tmp_path / "a" / "sdd.parquet")
    train = t.df[t.df["fold"] != t.test_fold]
    assert t.mean == pytest.approx(train[["x", "y"]].mean().to_numpy(), rel=1e-12)
    assert t.std == pytest.approx(train[["x", "y"]].std(ddof=0).to_numpy(), rel=1e-12)


def test_out_of_order_lines_give_the_same_table(tmp_path):
    root = write_synthetic_sdd(tmp_path / "sdd", {"hyang_7": 0.035})
    spec = spec_with(tmp_path)
    ref = run_pipeline(spec, root, tmp_path / "a", scenes=["hyang_7"])
    ann = sdd_video_path(root, "hyang_7")
    lines = ann.read_text().splitlines()
    rng = np.random.default_rng(0)
    ann.write_text("\n".join(lines[i] for i in rng.permutation(len(lines))) + "\n")
    out = run_pipeline(spec, root, tmp_path / "b", scenes=["hyang_7"])
    a, b = read_table(ref), read_table(out)
    pd.testing.assert_frame_equal(a.df, b.df)
    assert b.meta["reader"]["reordered_rows"] > 0


def test_fallback_scale_is_recorded_as_estimate(tmp_path):
    root = write_synthetic_sdd(tmp_path / "sdd", {"hyang_7": 0.035})
    # a second video with annotations but no landmark row
    d = root / "hyang" / "video13"
    d.mkdir(parents=True)
    d.joinpath("annotations.txt").write_text((root / "hyang" / "video7" / "annotations.txt").read_text())
    (root / "estimated_scales.yaml").write_text("hyang:\n  video13:\n    scale: 0.05\n    certainty: 0.5\n")
    spec = spec_with(tmp_path, extra="")
    spec.write_text(spec.read_text().replace('landmarks = "H_SDD.txt"',
                                             'landmarks = "H_SDD.txt"\nfallback = "estimated_scales.yaml"'))
    t = read_table(run_pipeline(spec, root, tmp_path / "o", scenes=["hyang_7", "hyang_13"]))
    rec = t.meta["transforms"]["hyang_13"]
    assert rec["estimate"] is True and rec["method"] == "fallback_scale" and rec["certainty"] == 0.5


@pytest.mark.parametrize("video,fps", [("hyang_7", 30.0), ("quad_0", 30.0)])
def test_real_sdd_displacements_match_annotations_times_landmark_scale(tmp_path, sdd_root, video, fps):
    from trajkit.datasets.geometry import read_landmark_table

    pairs = read_landmark_table(sdd_root / "H_SDD.txt")[video]
    scale = float(np.mean([p.metres / np.hypot(p.pixel_x, p.pixel_y) for p in pairs]))
    t = read_table(run_pipeline(spec_with(tmp_path, fps=fps), sdd_root, tmp_path / "o", scenes=[video]))
    assert t.meta["transforms"][video]["scale_m_per_px"] == pytest.approx(scale)
    check_displacements_match_annotations(t, sdd_root, video, scale)


def test_real_sdd_at_29_97_fps(tmp_path, sdd_root):
    t = read_table(run_pipeline(SPEC, sdd_root, tmp_path / "o", scenes=["hyang_8", "quad_1"]))
    df = t.df
    assert set(df["scene"]) == {"hyang_8", "quad_1"}
    assert sorted(df["fold"].unique()) == [0, 1, 2, 3, 4]
    # pedestrians walk at a human pace once in metres (median speed 0.5-2 m/s)
    ped = df[df["agent_type"] == "pedestrian"].sort_values(["scene", "agent_id", "frame"])
    g = ped.groupby(["scene", "agent_id"])
    step = np.hypot(g["x"].diff(), g["y"].diff())[g["frame"].diff() == 1] * 15.0
    assert 0.5 < float(step[step > 0.2].median()) < 2.0


def test_real_sdd_29_97_rows_interpolate_the_annotations(tmp_path, sdd_root):
    """At 29.97 fps each 15 Hz row is the linear interpolation in time of the two bracketing annotations x scale."""
    video = "hyang_8"
    t = read_table(run_pipeline(SPEC, sdd_root, tmp_path / "o", scenes=[video]))
    scale = t.meta["transforms"][video]["scale_m_per_px"]
    ann = _annotation_centres(sdd_root, video)
    checked = 0
    for aid, rows in t.df.groupby("agent_id"):
        a = ann[ann["agent_id"] == aid].sort_values("src_frame")
        ts = a["src_frame"].to_numpy() / 29.97
        np.testing.assert_allclose(rows["x"], np.interp(rows["t"], ts, a["u"]) * scale, atol=1e-9)
        np.testing.assert_allclose(rows["y"], -np.interp(rows["t"], ts, a["v"]) * scale, atol=1e-9)
        checked += len(rows)
    assert checked == len(t.df) > 500


def test_default_scenes_are_the_papers_where_present_else_every_video(tmp_path):
    from click.testing import CliRunner

    from trajkit.cli import main

    root = write_synthetic_sdd(tmp_path / "sdd", {"hyang_0": 0.035, "quad_0": 0.045}, n_agents=3, n_frames=200)
    r = CliRunner().invoke(main, ["run", "sdd", "--root", str(root), "--out", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert "scenes: the spec's list, 1 of 11 present: 1 read (hyang_0)" in r.output
    meta = read_table(tmp_path / "a" / "sdd.parquet").meta
    assert [s["scene"] for s in meta["sources"]] == ["hyang_0"]  # the paper's subset, where present
    assert "hyang_1" in meta["dropped"]["missing_videos"] and len(meta["dropped"]["missing_videos"]) == 10
    (root / "hyang" / "video0" / "annotations.txt").unlink()
    r = CliRunner().invoke(main, ["run", "sdd", "--root", str(root), "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert "scenes: all (none of the spec's 11 scenes is under the root): 1 read (quad_0)" in r.output
    meta = read_table(tmp_path / "b" / "sdd.parquet").meta
    assert [s["scene"] for s in meta["sources"]] == ["quad_0"] and meta["pipeline"]["scenes_chosen"].startswith("all")
    assert meta["dropped"]["missing_videos"] == []  # nothing asked for is missing: every video was read
