"""The ARATH fusion pipeline on small simulated bags: tracks checked against the simulator's truth, ROS1 and ROS2
giving the same table, and the perception / tracking pieces on their own."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from arath_helpers import small_bag
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.robot import fusion
from trajkit.robot.fusion import fuse_bag, fuse_lidar, load_spec
from trajkit.robot.perception import PerceptionSettings, association_scores, cluster, obstacles, summarise
from trajkit.robot.track_eval import evaluate
from trajkit.robot.tracking import Tracker, TrackerSettings
from trajkit.sim.truth_stats import by_body
from trajkit.table.schema import read_table


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fuse")
    return {"ros1": small_bag(d, "ros1"), "ros2": small_bag(d, "ros2", "mcap")}


@pytest.fixture(scope="module")
def fused(bags: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("out1")
    fuse_lidar(bags["ros1"], out)
    return out


def test_tracks_match_ground_truth(bags: dict[str, Path], fused: Path) -> None:
    """Regression floors on the whole pipeline (the metrics themselves are checked against hand-computed values in
    test_metrics_of_a_hand_built_scene_are_the_hand_computed_ones). Floors set from what the honest world gives
    (bodies not the perception's prior; measured on this bag:
    MOTA 0.750, IDF1 0.857, HOTA 0.640, RMSE 0.296 m, class accuracy 0.838): the adult cows are all found, half of
    the calves' scans are missed (small bodies, beside their mother: merged clusters, prior mismatch)."""
    m = evaluate(bags["ros1"], fused)
    assert m["MOTA"] >= 0.70, m
    assert m["IDF1"] >= 0.80, m
    assert m["HOTA"] >= 0.58, m
    assert m["RMSE m"] <= 0.32, m
    assert m["class accuracy"] >= 0.80, m
    assert m["ground-truth objects"] > 100  # the scenario does put cows in view
    body = by_body(bags["ros1"], fused)
    assert body["cow"]["recall"] >= 0.95 and body["cow"]["RMSE m"] <= 0.28, body  # measured 1.00, 0.252 m
    assert body["calf"]["recall"] >= 0.4, body  # measured 0.50: calves are where it breaks


def _hand_scene(monkeypatch: pytest.MonkeyPatch) -> None:
    """Ten scans (stamps 0..9 s), robot at the origin, three true objects in view (100 LiDAR returns each):
    cow A at (1, 0), cow B at (-3, 0), a trough S at (0, 4). Tracks: 1 on A in every scan, 0.12 m off (x + 0.12);
    2 on B in scans 0-4; 3 on B in scans 6-9 (scan 5 missed, then B's identity switches from 2 to 3); 4 labelled a
    cow on the trough in scans 0-1 (two false positives: no cow there); 5 labelled a trough on it in scans 2-9."""
    from trajkit.robot import track_eval

    n = 10
    ids = np.array(["A", "B", "S"], dtype=object)
    classes = np.array(["cow", "cow", "trough"], dtype=object)
    gxy = np.array([[1.0, 0.0], [-3.0, 0.0], [0.0, 4.0]])
    truth = track_eval.Truth(stamps=np.arange(n, dtype=np.int64) * 10**9, ids=[ids] * n, classes=[classes] * n,
                             xy=[gxy] * n, returns=[np.full(3, 100.0)] * n, robot_stamps=np.array([0, 10**10]),
                             robot_xy=np.zeros((2, 2)))
    rows = [(k, 1, "cow", 1.12, 0.0) for k in range(n)]
    rows += [(k, 2, "cow", -3.0, 0.0) for k in range(5)] + [(k, 3, "cow", -3.0, 0.0) for k in range(6, n)]
    rows += [(k, 4, "cow", 0.0, 4.0) for k in range(2)] + [(k, 5, "trough", 0.0, 4.0) for k in range(2, n)]
    tracks = pd.DataFrame(rows, columns=["scan", "track_id", "label", "x", "y"])
    tracks["stamp_ns"] = tracks.pop("scan").astype(np.int64) * 10**9
    monkeypatch.setattr(track_eval, "read_truth", lambda bag, spec: truth)
    monkeypatch.setattr(track_eval, "read_scan_tracks", lambda d, scene: tracks)


def test_metrics_of_a_hand_built_scene_are_the_hand_computed_ones(monkeypatch: pytest.MonkeyPatch) -> None:
    """`evaluate` on `_hand_scene`, every figure computed by hand (match radius 1 m, HOTA similarity 1 - d):
    - 20 cow detections to find; 19 found (B missed in scan 5), 2 false positives (track 4), 1 ID switch (B: 2 -> 3):
      MOTA = 1 - (1 + 2 + 1) / 20 = 0.8;
    - IDF1: the best one-to-one identities are A-1 (10 scans) and B-2 (5): IDTP = 15 over 20 true and
      10 + 5 + 4 + 2 = 21 tracked detections: 2 * 15 / 41;
    - HOTA, the mean over the 19 thresholds alpha = 0.05 .. 0.95: A-1's similarity is 0.88, so for alpha <= 0.85
      (17 of them) all 19 pairs match: DetA = 19 / (19 + 1 + 2), AssA = (10 * 1 + 5 * 5/10 + 4 * 4/10) / 19 (each
      pair weighted by TPA / (TPA + FNA + FPA) of its two identities); for alpha 0.90 and 0.95 only B's 9:
      DetA = 9 / (9 + 11 + 12), AssA = (5 * 5/10 + 4 * 4/10) / 9; HOTA_alpha = sqrt(DetA * AssA);
    - RMSE over the 19 matched pairs: sqrt(10 * 0.12^2 / 19);
    - class accuracy, every object against every track: 10 + 9 + 8 correct of 10 + 9 + 2 + 8 pairs (track 4, a "cow"
      on the trough, is wrong twice); the trough's own track (5) is no cow track, so it is no false positive."""
    _hand_scene(monkeypatch)
    m = evaluate(Path("hand.bag"), Path("unused"))
    assert m["ground-truth objects"] == 20 and m["misses"] == 1 and m["false positives"] == 2
    assert m["ID switches"] == 1 and m["scans"] == 10
    assert m["MOTA"] == pytest.approx(0.8, abs=1e-12)
    assert m["IDF1"] == pytest.approx(30 / 41, abs=1e-12)
    assert m["recall"] == pytest.approx(19 / 20) and m["precision"] == pytest.approx(19 / 21)
    low = math.sqrt(19 / 22 * (10 + 2.5 + 1.6) / 19)
    high = math.sqrt(9 / 32 * (2.5 + 1.6) / 9)
    assert m["HOTA"] == pytest.approx((17 * low + 2 * high) / 19, abs=1e-9)
    assert m["RMSE m"] == pytest.approx(math.sqrt(10 * 0.12**2 / 19), abs=1e-12)
    assert m["class accuracy"] == pytest.approx(27 / 29, abs=1e-12)


def test_table_is_canonical_with_cows_and_the_controlled_robot(fused: Path) -> None:
    t = read_table(fused / "small.parquet")
    df = t.df
    assert set(df["dataset"]) == {"arath"}
    types = df.groupby("agent_id", observed=True)["agent_type"].first().astype(str)
    assert types.loc[0] == "robot" and (types.drop(0) == "cow").all() and len(types) >= 5
    assert df.loc[df["agent_id"] == 0, "controlled"].all() and not df.loc[df["agent_id"] != 0, "controlled"].any()
    assert np.allclose(np.diff(np.unique(df["t"])), 1 / 15)
    assert sorted(df["fold"].unique()) == [0, 1, 2, 3, 4]
    assert t.meta["counts"]["scans"] == 49 and t.meta["frames"]["lidar"] == "velodyne"


def test_ros1_and_ros2_bags_give_the_same_tracks(bags: dict[str, Path]) -> None:
    spec = load_spec()
    a = fuse_bag(bags["ros1"], spec, max_scans=20)
    b = fuse_bag(bags["ros2"], spec, max_scans=20)
    cols = ["agent_id", "agent_type", "t", "x", "y"]
    pd.testing.assert_frame_equal(a.tracks[cols], b.tracks[cols])
    assert a.n_points == b.n_points


def test_cli_fuse_then_eval_prints_metrics(bags: dict[str, Path], tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["fuse-lidar", "--bag", str(bags["ros2"]), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o" / "small_mcap.parquet").is_file()
    r = CliRunner().invoke(main, ["eval-tracks", "--bag", str(bags["ros2"]), "--tracks", str(tmp_path / "o"),
                                  "--report", str(tmp_path / "m.md")])
    assert r.exit_code == 0, r.output
    mota = float(next(line for line in r.output.splitlines() if line.startswith("MOTA ")).split()[1])
    assert mota >= 0.70
    assert "| IDF1 |" in (tmp_path / "m.md").read_text()


def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every entry under `root` (hidden ones included): file bytes, or None for a folder."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def test_fusing_into_a_folder_keeps_the_other_scenes(bags: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "o"
    fuse_lidar(bags["ros2"], out)
    other = _snapshot(out)
    assert set(other) == {"scan_rate", "scan_rate/small_mcap.parquet", "small_mcap.parquet"}
    for _ in range(2):  # a new scene in the folder, then the same scene again (replaced in place)
        _, paths = fuse_lidar(bags["ros1"], out)
        now = _snapshot(out)
        assert set(now) == set(other) | {"scan_rate/small.parquet", "small.parquet"}  # no staging left behind
        assert {k: now[k] for k in other} == other
        assert paths == {"table": out / "small.parquet", "scan_tracks": out / "scan_rate" / "small.parquet"}
    assert read_table(out / "small.parquet").meta["counts"]["scans"] == 49


def _fail_writing_the_table(monkeypatch: pytest.MonkeyPatch) -> None:
    """The scan-rate file is written, then the main table fails half-way (a disk filling up)."""
    def boom(table: object, path: Path) -> Path:
        Path(path).write_bytes(b"half a table")
        raise OSError(28, "No space left on device", str(path))
    monkeypatch.setattr(fusion, "write_table", boom)


def test_a_failure_writing_the_table_leaves_no_new_files_and_no_folder(
        bags: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _fail_writing_the_table(monkeypatch)
    with pytest.raises(OSError, match="No space left"):
        fuse_lidar(bags["ros1"], tmp_path / "new" / "o")
    assert list(tmp_path.iterdir()) == []  # neither the output folder nor its new parent, nor a staging folder
    r = CliRunner().invoke(main, ["fuse-lidar", "--bag", str(bags["ros1"]), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "No space left on device" in r.output, r.output
    assert list(tmp_path.iterdir()) == []


def test_a_failure_leaves_an_existing_folder_as_it_was(
        bags: dict[str, Path], fused: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "o"
    fuse_lidar(bags["ros2"], out)  # another scene, and an older pair of this scene's files
    (out / "small.parquet").write_bytes(b"old table")
    (out / "scan_rate" / "small.parquet").write_bytes(b"old scan-rate tracks")
    before = _snapshot(out)
    with monkeypatch.context() as m:
        _fail_writing_the_table(m)
        with pytest.raises(OSError):
            fuse_lidar(bags["ros1"], out)
    assert _snapshot(out) == before
    # the last step fails (moving the new table onto the old one): the scan-rate file already moved is put back
    real_replace = os.replace

    def replace(src: str | os.PathLike, dst: str | os.PathLike) -> None:
        if Path(dst) == out / "small.parquet":
            raise PermissionError(13, "Permission denied", str(dst))
        real_replace(src, dst)
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(PermissionError):
        fuse_lidar(bags["ros1"], out)
    assert _snapshot(out) == before
    (out / "small.parquet").unlink()
    (out / "scan_rate" / "small.parquet").unlink()
    (out / "scan_rate" / "small_mcap.parquet").unlink()
    (out / "scan_rate").rmdir()
    before = _snapshot(out)
    with pytest.raises(PermissionError):
        fuse_lidar(bags["ros1"], out)
    assert _snapshot(out) == before  # the scan_rate folder made for this run is gone again
    monkeypatch.undo()
    fuse_lidar(bags["ros1"], out)
    assert (out / "small.parquet").read_bytes() == (fused / "small.parquet").read_bytes()


def _terrain(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.05 * x - 0.03 * y + 0.5 * np.exp(-((x - 6) ** 2 + (y - 2) ** 2) / 18.0)


def test_grid_ground_extraction_copes_with_slope_and_bumps() -> None:
    rng = np.random.default_rng(0)
    r = np.sqrt(rng.uniform(3**2, 15**2, 20000))
    a = rng.uniform(0, 2 * np.pi, 20000)
    gx, gy = r * np.cos(a), r * np.sin(a)
    ground = np.column_stack([gx, gy, _terrain(gx, gy) + rng.normal(0, 0.02, 20000)])
    # two "animals": boxes of points 0.6..1.3 m above the local ground, one at 13 m with no ground under it
    objs = []
    for cx, cy in ((7.0, 2.0), (-12.5, 5.0)):
        ox, oy = cx + rng.uniform(-1, 1, 300), cy + rng.uniform(-0.4, 0.4, 300)
        objs.append(np.column_stack([ox, oy, _terrain(ox, oy) + rng.uniform(0.6, 1.3, 300)]))
    pts = np.concatenate([ground] + objs)
    s = PerceptionSettings()
    is_obst, h = obstacles(pts, s)
    assert is_obst[:20000].mean() < 0.005
    assert is_obst[20000:].mean() > 0.9
    for method in ("grid", "dbscan"):
        s.cluster_method = method
        labels, sel = cluster(pts[is_obst], s)
        cl = summarise(labels, pts[is_obst][sel], h[is_obst][sel], np.zeros(2), s)
        assert len(cl) == 2, method
        assert np.allclose(sorted(cl.centre[:, 0]), [-12.5, 7.0], atol=0.6), method
    # one plane is not enough on this ground: RANSAC keeps more of it as obstacles
    plane = PerceptionSettings(ground_method="plane")
    assert obstacles(pts, plane)[0][:20000].mean() > is_obst[:20000].mean()


def test_association_uses_column_overlap_when_rows_overlap() -> None:
    clusters = np.array([[100, 200, 200, 230], [400, 200, 500, 230]], float)
    dets = np.array([[95, 150, 205, 300], [100, 400, 200, 500]], float)
    sc = association_scores(clusters, dets)
    assert sc[0, 0] > 0.9  # same columns, rows overlap (sparse LiDAR rows inside the box)
    assert sc[0, 1] == 0.0  # same columns but no row overlap
    assert sc[1, 0] == 0.0


def test_tracker_keeps_identities_through_a_crossing_and_votes_classes() -> None:
    tr = Tracker(TrackerSettings())
    rng = np.random.default_rng(0)
    for k in range(60):
        t = k * 0.1
        z = np.array([[t * 1.0, 0.0], [6.0 - t * 1.0, 0.8]]) + rng.normal(0, 0.05, (2, 2))
        if k == 30:
            z = z[:1]  # one missed detection
        cls = ["cow", "horse" if k % 5 == 0 else None][: len(z)]
        tr.step(int(t * 1e9), z, cls)
    tracks = tr.tracks()
    assert len(tracks) == 2
    assert [t.label for t in tracks] == ["cow", "horse"]
    ends = [t.history[-1][1] for t in tracks]
    assert ends[0] > 5.0 and ends[1] < 1.0  # each track followed its own target
