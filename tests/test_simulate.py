"""The herd simulator: real bags with the promised topics, layouts and truth; the response model; determinism."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from arath_helpers import small_bag
from scipy.spatial.transform import Rotation

from trajkit.core.errors import TrajkitError
from trajkit.robot import poses
from trajkit.robot.bags import BagReader, BagWriter, cloud_to_xyz, header, stamp_ns, xyz_to_cloud
from trajkit.sim.herd import CLOUD_POINT_STEP, TOPICS, HerdConfig, flight_zone_response, simulate_herd
from trajkit.sim.world import Herd, Robot


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return small_bag(tmp_path_factory.mktemp("sim1"), "ros1")


def test_bag_has_every_sensor_topic_with_the_right_types(ros1_bag: Path) -> None:
    with BagReader(ros1_bag) as r:
        assert r.topics == {
            TOPICS["cloud"]: "sensor_msgs/msg/PointCloud2",
            TOPICS["detections"]: "vision_msgs/msg/Detection2DArray",
            TOPICS["camera_info"]: "sensor_msgs/msg/CameraInfo",
            TOPICS["odom"]: "nav_msgs/msg/Odometry",
            TOPICS["tf_static"]: "tf2_msgs/msg/TFMessage",
            TOPICS["truth_objects"]: "vision_msgs/msg/Detection3DArray",
            TOPICS["truth_robot"]: "nav_msgs/msg/Odometry",
        }
        assert r.counts[TOPICS["cloud"]] == 49  # 10 Hz over 5 s, strictly inside the odometry span
        assert r.counts[TOPICS["odom"]] == 251  # 50 Hz
        clouds = [m for _, _, m in r.messages([TOPICS["cloud"]])][:3]
        truth = [m for _, _, m in r.messages([TOPICS["truth_objects"]])][:1]
    c = clouds[0]
    assert c.point_step == CLOUD_POINT_STEP and c.height == 16 and c.width * c.height == 28800
    assert [(f.name, f.offset) for f in c.fields] == [("x", 0), ("y", 4), ("z", 8), ("intensity", 16), ("ring", 20)]
    xyz = cloud_to_xyz(c)
    assert 8000 < len(xyz) < 28800  # no-returns (sky) are NaN and dropped
    rng = np.linalg.norm(xyz, axis=1)
    assert rng.max() < 60.0 and np.percentile(rng, 5) > 0.5
    ids = [d.id for d in truth[0].detections]
    assert sum(i.startswith("cow_") for i in ids) == 8 and any(i.startswith("tree_") for i in ids)


def test_same_seed_same_bag_content(tmp_path: Path) -> None:
    def truth(path: Path) -> list[tuple]:
        with BagReader(path) as r:
            return [(stamp_ns(m.header), tuple((d.id, d.bbox.center.position.x) for d in m.detections))
                    for _, _, m in r.messages([TOPICS["truth_objects"]])]

    cfg = dict(n_cows=3, duration_s=1.0, seed=7)
    simulate_herd(HerdConfig(**cfg), tmp_path / "a.bag")
    simulate_herd(HerdConfig(**cfg), tmp_path / "b.bag")
    simulate_herd(HerdConfig(**{**cfg, "seed": 8}), tmp_path / "c.bag")
    assert truth(tmp_path / "a.bag") == truth(tmp_path / "b.bag")
    assert truth(tmp_path / "a.bag") != truth(tmp_path / "c.bag")


def test_ros2_mcap_and_sqlite3_bags_are_written(tmp_path: Path) -> None:
    for storage in ("mcap", "sqlite3"):
        out = tmp_path / f"run_{storage}"
        simulate_herd(HerdConfig(n_cows=2, duration_s=1.0, seed=1), out, fmt="ros2", storage=storage)
        assert (out / "metadata.yaml").is_file()
        with BagReader(out) as r:
            assert r.counts[TOPICS["cloud"]] == 9
            msgs = [m for _, _, m in r.messages([TOPICS["detections"]])]
        assert msgs and all(m.header.frame_id == "camera_optical_frame" for m in msgs)
    assert not list(tmp_path.glob(".*"))  # no temporary leftovers


def test_flight_zone_response_moves_cows_away_faster_when_closer_and_headed_at() -> None:
    robot = np.zeros(2)
    cows = np.array([[2.0, 0.0], [5.0, 0.0], [0.0, 5.0], [10.0, 0.0]])
    v = flight_zone_response(cows, robot, np.array([1.0, 0.0]), 6.5)
    assert (v[:3] @ np.array([1.0, 0.0]))[:2].min() > 0  # away from the robot along +x
    assert v[2, 1] > 0  # the cow to the side moves to +y
    speed = np.linalg.norm(v, axis=1)
    assert speed[0] > speed[1] > 0  # closer -> faster
    assert speed[1] > speed[2]  # same distance, robot heading at cow 1 but not at cow 2
    assert speed[3] == 0.0  # outside the flight zone


def test_response_model_is_swappable_and_initial_herd_depends_only_on_seed() -> None:
    cfg = HerdConfig(n_cows=5, seed=2)

    def herd() -> Herd:
        return Herd(cfg, np.random.default_rng(0), np.zeros((0, 2)))

    a, b = herd(), herd()
    assert np.array_equal(a.xy, b.xy)
    robot = Robot(np.array([a.xy[0] - [2.0, 0.0], a.xy[0] + [5.0, 0.0]]), np.random.default_rng(0), (1.0, 1.0))
    calls = []

    def push_north(cow_xy, robot_xy, robot_vel, zone):
        calls.append(len(cow_xy))
        return np.tile([0.0, 1.0], (len(cow_xy), 1))

    for _ in range(50):
        a.step(0.02, np.random.default_rng(1), robot, push_north, 6.5, 60.0)
        b.step(0.02, np.random.default_rng(1), robot, lambda c, *_: np.zeros_like(c), 6.5, 60.0)
    assert calls and calls[0] == 5
    assert (a.xy[:, 1] - b.xy[:, 1]).mean() > 0.3


def test_pointcloud_layout_follows_field_offsets_and_row_padding() -> None:
    ts = BagWriter(Path("unused.bag")).ts
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(12, 3)).astype(np.float32)
    ring = np.arange(12, dtype=np.uint16)
    # fields out of order and padded: ring first, z before x, 32-byte records
    layout = [("ring", 0), ("z", 4), ("x", 12), ("y", 20)]
    msg = xyz_to_cloud(ts, header(ts, 0, "l"), {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], "ring": ring},
                       layout, 32, height=3)
    assert np.allclose(cloud_to_xyz(msg), xyz)
    # rows padded to 8 extra bytes each
    data = np.asarray(msg.data).reshape(3, 4 * 32)
    padded = np.concatenate([data, np.zeros((3, 8), np.uint8)], axis=1).reshape(-1)
    msg.data, msg.row_step = padded, 4 * 32 + 8
    assert np.allclose(cloud_to_xyz(msg), xyz)
    msg.fields = [f for f in msg.fields if f.name != "y"]
    with pytest.raises(TrajkitError, match=r"lacks field\(s\) \['y'\]"):
        cloud_to_xyz(msg, "/points")


def test_tf_tree_composes_and_inverts_chains() -> None:
    tree = poses.TfTree()
    a = poses.from_quat(Rotation.from_euler("z", 0.3).as_quat(), [1.0, 2.0, 0.5])
    b = poses.from_quat(Rotation.from_euler("y", -0.2).as_quat(), [0.1, 0.0, 0.3])
    tree.add("base", "lidar", a)
    tree.add("base", "cam", b)
    p = np.array([[1.0, -2.0, 3.0]])
    in_base = poses.apply(b, p)
    assert np.allclose(poses.apply(tree.lookup("lidar", "cam"), p), poses.apply(poses.inv(a), in_base))
    assert np.allclose(tree.lookup("cam", "lidar") @ tree.lookup("lidar", "cam"), np.eye(4))
    with pytest.raises(TrajkitError, match="frames present: base, cam, lidar"):
        tree.lookup("lidar", "gps")


def test_pose_track_interpolates_position_and_orientation() -> None:
    q = np.array([Rotation.from_euler("z", y).as_quat() for y in (0.0, 1.0)])
    pt = poses.PoseTrack(np.array([0, 1_000_000_000]), np.array([[0.0, 0, 0], [2.0, 0, 0]]), q)
    t = pt.at(np.array([250_000_000]))[0]
    assert np.allclose(t[:3, 3], [0.5, 0, 0]) and np.isclose(poses.yaw_of(t), 0.25)
    with pytest.raises(TrajkitError, match="does not cover scan 0"):
        pt.check_covers(np.array([2_000_000_000]), "scan")
