"""Pixel->world transforms: landmark distances, RANSAC homography from correspondences, matrix files."""

import numpy as np
import pytest

from trajkit.core.errors import TrajkitError
from trajkit.datasets import geometry
from trajkit.datasets.samples import write_synthetic_sdd


def test_landmark_table_gives_mean_scale_and_spread(tmp_path):
    write_synthetic_sdd(tmp_path, {"hyang_7": 0.04}, n_agents=2, n_frames=30)
    pairs = geometry.read_landmark_table(tmp_path / "H_SDD.txt")["hyang_7"]
    t = geometry.from_landmark_distances("hyang_7", pairs, "H_SDD.txt")
    assert t.matrix[0, 0] == pytest.approx(0.04, rel=1e-9)
    assert t.matrix[1, 1] == pytest.approx(-0.04, rel=1e-9)  # image v down -> world y up
    assert t.record()["spread_rel"] == pytest.approx(0.01, rel=1e-6)
    x, y = t.apply(np.array([100.0]), np.array([50.0]))
    assert (x[0], y[0]) == pytest.approx((4.0, -2.0))


def test_real_sdd_landmarks_match_published_ratio(sdd_root):
    table = geometry.read_landmark_table(sdd_root / "H_SDD.txt")
    t = geometry.from_landmark_distances("hyang_8", table["hyang_8"], "H_SDD.txt")
    # H_SDD.txt's own Ratio column for hyang_8: A 0.034592381, B 0.035264078
    assert t.matrix[0, 0] == pytest.approx((0.034592381 + 0.035264078) / 2, rel=1e-6)


def test_zero_distance_landmark_is_refused(tmp_path):
    p = tmp_path / "H.txt"
    p.write_text("File\tVersion\tMeters\tPixel X\tPixel Y\nquad_0.jpg\tA\t12.8\t0\t0\n")
    pairs = geometry.read_landmark_table(p)["quad_0"]
    with pytest.raises(TrajkitError, match=r"H\.txt:2: degenerate landmark quad_0 A"):
        geometry.from_landmark_distances("quad_0", pairs, str(p))


def _write_corr(path, px, world):
    rows = ["u,v,x,y"] + [f"{a},{b},{c},{d}" for (a, b), (c, d) in zip(px, world, strict=True)]
    path.write_text("\n".join(rows) + "\n")


def test_correspondences_recover_a_homography(tmp_path):
    H = np.array([[0.03, 0.002, 1.0], [0.001, -0.031, 20.0], [1e-6, 2e-6, 1.0]])
    px = np.array([[100, 100], [1200, 80], [1150, 900], [90, 950], [600, 500], [300, 700]], float)
    w = np.c_[px, np.ones(len(px))] @ H.T
    world = w[:, :2] / w[:, 2:]
    _write_corr(tmp_path / "c.csv", px, world)
    t = geometry.from_correspondences(tmp_path / "c.csv")
    assert t.record()["reprojection_rms_m"] < 1e-6
    x, y = t.apply(np.array([640.0]), np.array([360.0]))
    ref = H @ np.array([640.0, 360.0, 1.0])
    assert (x[0], y[0]) == pytest.approx((ref[0] / ref[2], ref[1] / ref[2]), abs=1e-6)


def test_correspondences_refuse_bad_fits(tmp_path):
    px = np.array([[100, 100], [1200, 80], [1150, 900], [90, 950], [600, 500]], float)
    world = px * 0.03
    world[4] += [3.0, -2.0]  # one landmark badly measured
    _write_corr(tmp_path / "bad.csv", px, world)
    with pytest.raises(TrajkitError, match="reprojection error .* exceeds"):
        geometry.from_correspondences(tmp_path / "bad.csv", max_reproj_error_m=0.25, ransac_threshold_m=5.0)
    line = np.array([[0, 0], [10, 10], [20, 20], [30, 30]], float)
    _write_corr(tmp_path / "line.csv", line, line * 0.1)
    with pytest.raises(TrajkitError, match="collinear"):
        geometry.from_correspondences(tmp_path / "line.csv")
    _write_corr(tmp_path / "few.csv", px[:3], world[:3])
    with pytest.raises(TrajkitError, match="at least 4"):
        geometry.from_correspondences(tmp_path / "few.csv")


def test_matrix_file(tmp_path):
    (tmp_path / "H.txt").write_text("0.05 0 0\n0 -0.05 0\n0 0 1\n")
    assert geometry.from_matrix_file(tmp_path / "H.txt").matrix[0, 0] == 0.05
    (tmp_path / "bad.txt").write_text("1 0\n0 1\n")
    with pytest.raises(TrajkitError, match="3x3"):
        geometry.from_matrix_file(tmp_path / "bad.txt")
    (tmp_path / "sing.txt").write_text("1 0 0\n2 0 0\n0 0 1\n")
    with pytest.raises(TrajkitError, match="singular"):
        geometry.from_matrix_file(tmp_path / "sing.txt")
