"""Bad input to `trajkit fuse-lidar`: one clear line naming the bag / topic / stamp, exit code 2, no traceback and
no output left behind."""

from __future__ import annotations

import copy
import shutil
from pathlib import Path

import numpy as np
import pytest
from arath_helpers import rewrite_bag, small_bag
from click.testing import CliRunner

from trajkit.cli import main
from trajkit.sim.herd import TOPICS

CLOUD = "sensor_msgs/msg/PointCloud2"


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return small_bag(tmp_path_factory.mktemp("src"), "ros1", n_cows=3, duration_s=2.0)


def run_fuse(bag: Path, out: Path, *extra: str) -> tuple[int, str]:
    r = CliRunner().invoke(main, ["fuse-lidar", "--bag", str(bag), "--out", str(out), *extra])
    return r.exit_code, r.output


def assert_clean_failure(code: int, output: str, out: Path, *needles: str) -> None:
    assert code == 2, output
    lines = [x for x in output.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("trajkit: error: "), output
    assert "Traceback" not in output
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert not out.exists() or not any(out.rglob("*.parquet")), list(out.rglob("*"))


def test_good_bag_passes(good: Path, tmp_path: Path) -> None:
    code, output = run_fuse(good, tmp_path / "o")
    assert code == 0, output
    assert (tmp_path / "o" / "small.parquet").is_file()


def test_missing_topic_lists_the_topics_present(good: Path, tmp_path: Path) -> None:
    bad = rewrite_bag(good, tmp_path / "nodet.bag",
                      lambda tp, ty, t, m: [] if tp == TOPICS["detections"] else [(tp, ty, t, m)])
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", "nodet.bag", "/camera/detections", "topics present:",
                         "/velodyne_points [sensor_msgs/msg/PointCloud2]")
    code, output = run_fuse(good, tmp_path / "o2", "--spec", str(_spec(tmp_path, 'cloud = "/points"')))
    assert_clean_failure(code, output, tmp_path / "o2", "no point cloud topic '/points'", "/velodyne_points")


def _spec(tmp_path: Path, topics: str = "", pipeline: str = "") -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(f"[pipeline]\n{pipeline}\n[topics]\n{topics}\n")
    return p


@pytest.mark.parametrize("damage", ["truncate", "garbage", "header"])
def test_truncated_or_corrupt_bag_names_the_file_and_leaves_nothing(good: Path, tmp_path: Path, damage: str) -> None:
    bad = tmp_path / f"{damage}.bag"
    data = bytearray(good.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        rng = np.random.default_rng(0)
        mid = len(data) // 3
        data[mid : mid + 4096] = rng.integers(0, 256, 4096, dtype=np.uint8).tobytes()
        data = data[: len(data) * 2 // 3]
    else:
        data[:13] = b"#NOTABAG V9.9"
    bad.write_bytes(bytes(data))
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", f"{damage}.bag", "not a readable bag")


def test_truncated_ros2_bag(good: Path, tmp_path: Path) -> None:
    src = small_bag(tmp_path, "ros2", "mcap", n_cows=2, duration_s=1.0)
    bad = tmp_path / "cut_mcap"
    shutil.copytree(src, bad)
    f = next(bad.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", "cut_mcap", "not a readable bag")


def test_no_tf_between_camera_and_lidar(good: Path, tmp_path: Path) -> None:
    def drop_camera(tp, ty, t, m):
        if tp == TOPICS["tf_static"]:
            m = copy.copy(m)
            m.transforms = [x for x in m.transforms if "camera" not in x.child_frame_id]
        return [(tp, ty, t, m)]

    bad = rewrite_bag(good, tmp_path / "notf.bag", drop_camera)
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", "no transform between frames 'camera_optical_frame' and "
                         "'velodyne'", "frames present: base_link, velodyne")


def test_odometry_not_covering_a_scan(good: Path, tmp_path: Path) -> None:
    cut = None

    def early_odom(tp, ty, t, m):
        nonlocal cut
        cut = cut or t + 1_000_000_000
        return [] if tp == TOPICS["odom"] and t > cut else [(tp, ty, t, m)]

    bad = rewrite_bag(good, tmp_path / "shortodom.bag", early_odom)
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", "shortodom.bag", "/odom does not cover /velodyne_points scan")


def test_empty_scan_is_an_error_unless_skipping_is_asked_for(good: Path, tmp_path: Path) -> None:
    n = 0

    def empty_fifth(tp, ty, t, m):
        nonlocal n
        if tp == TOPICS["cloud"]:
            n += 1
            if n == 5:
                m = copy.copy(m)
                m.width, m.height, m.row_step, m.data = 0, 0, 0, np.zeros(0, np.uint8)
        return [(tp, ty, t, m)]

    bad = rewrite_bag(good, tmp_path / "empty.bag", empty_fifth)
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", "empty.bag", "/velodyne_points: scan 4", "is empty")
    code, output = run_fuse(bad, tmp_path / "o", "--spec", str(_spec(tmp_path, pipeline="skip_empty_scans = true")))
    assert code == 0, output


def test_messages_out_of_order(good: Path, tmp_path: Path) -> None:
    n = 0
    kept = {}

    def swap_stamps(tp, ty, t, m):
        nonlocal n
        if tp == TOPICS["cloud"]:
            n += 1
            if n == 6:
                kept["stamp"] = m.header.stamp
            if n == 8:  # a scan stamped before the one written two scans earlier
                m = copy.copy(m)
                m.header = copy.copy(m.header)
                m.header.stamp = kept["stamp"]
        return [(tp, ty, t, m)]

    bad = rewrite_bag(good, tmp_path / "order.bag", swap_stamps)
    code, output = run_fuse(bad, tmp_path / "o")
    assert_clean_failure(code, output, tmp_path / "o", "order.bag", "topic /velodyne_points: messages out of order "
                         "at message 7")


def test_simulator_refuses_bad_settings(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["simulate", "herd", "--out", str(tmp_path / "x.bag"), "--cows", "0"])
    assert r.exit_code == 2 and "--cows must be in 1..500" in r.output
    r = CliRunner().invoke(main, ["simulate", "herd", "--out", str(tmp_path / "x"), "--duration", "1"])
    assert r.exit_code == 2 and "must end in .bag" in r.output
    assert not list(tmp_path.iterdir())
