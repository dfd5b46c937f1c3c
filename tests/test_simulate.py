"""The herd simulator: real bags with the promised topics, layouts and truth; bodies drawn apart from the perception's
prior; grazing walks and following; the response models (point of balance, strength 0); occlusion; determinism."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from arath_helpers import small_bag
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from trajkit.cli import main
from trajkit.core.errors import TrajkitError
from trajkit.robot import poses
from trajkit.robot.bags import BagReader, BagWriter, cloud_to_xyz, header, xyz_to_cloud
from trajkit.robot.fusion import load_spec
from trajkit.sim.bodies import PARTS, Bodies, Primitives
from trajkit.sim.herd import (
    CLOUD_POINT_STEP,
    TOPICS,
    HerdConfig,
    PointOfBalanceResponse,
    flight_zone_response,
    simulate_herd,
)
from trajkit.sim.lidar import Lidar
from trajkit.sim.world import Herd, Robot, Terrain, make_world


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


def test_same_seed_gives_a_byte_identical_bag(tmp_path: Path) -> None:
    cfg = dict(n_cows=6, duration_s=1.0, seed=7)
    simulate_herd(HerdConfig(**cfg), tmp_path / "a.bag")
    simulate_herd(HerdConfig(**cfg), tmp_path / "b.bag")
    simulate_herd(HerdConfig(**{**cfg, "seed": 8}), tmp_path / "c.bag")
    a = (tmp_path / "a.bag").read_bytes()
    assert a == (tmp_path / "b.bag").read_bytes()
    assert a != (tmp_path / "c.bag").read_bytes()


def test_truth_reports_body_class_and_unoccluded_returns(ros1_bag: Path) -> None:
    with BagReader(ros1_bag) as r:
        msgs = [m for _, _, m in r.messages([TOPICS["truth_objects"]])]
    kinds, ratio = set(), []
    for m in msgs:
        for d in m.detections:
            res = {h.hypothesis.class_id: h.hypothesis.score for h in d.results}
            assert d.results[1].hypothesis.class_id == "lidar_returns"
            assert res["lidar_returns"] <= res["lidar_unoccluded"]
            kinds |= {k for k in res if k.startswith("body:")}
            if d.id.startswith("cow") and res["lidar_unoccluded"] > 0:
                ratio.append(res["lidar_returns"] / res["lidar_unoccluded"])
    assert {"body:cow", "body:tree"} <= kinds
    assert 0.0 < np.mean(ratio) < 1.0  # some cows are partly hidden, most are seen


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


def test_storage_with_a_ros1_bag_is_refused_not_ignored(tmp_path: Path) -> None:
    """--storage names a ROS2 storage plugin: given with a ROS1 bag (the default format), the command refuses it in
    one line naming the option and writes nothing, rather than silently writing a .bag without it."""
    out = tmp_path / "x.bag"
    for extra in (["--storage", "sqlite3"], ["--storage", "mcap", "--format", "ros1"]):
        r = CliRunner().invoke(main, ["simulate", "herd", "--out", str(out), "--cows", "2", "--duration", "1", *extra])
        assert r.exit_code == 2, r.output
        assert r.output.strip().splitlines() == ["trajkit: error: --storage is for ROS2 bags (--format ros2); "
                                                  "a ROS1 .bag has no storage plugin"]
        assert "Traceback" not in r.output and not out.exists() and not list(tmp_path.iterdir())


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


def test_bodies_are_drawn_apart_from_the_perception_prior() -> None:
    prior = load_spec().perception
    b = Bodies.draw(np.random.default_rng(0), HerdConfig(n_cows=3000))
    kinds, counts = np.unique(b.kind, return_counts=True)
    assert dict(zip(kinds, counts / 3000, strict=True)) == pytest.approx({"calf": 0.2, "cow": 0.65, "large": 0.15},
                                                                         abs=0.03)
    for k in kinds:  # every class's barrel differs from the prior (1.15 x 0.40 m at 0.95 m)
        assert abs(b.a[b.kind == k].mean() - prior.object_axes_m[0]) > 0.15, k
    assert abs(b.b.mean() - prior.object_axes_m[1]) > 0.08  # the herd is narrower (large cows are about as wide)
    heights = {k: b.centre_height[b.kind == k].mean() for k in kinds}
    assert heights["calf"] < prior.object_centre_height_m - 0.2 < prior.object_centre_height_m + 0.1 < heights["large"]
    assert b.a[b.kind == "cow"].std() > 0.04  # sizes vary within a class
    parts = b.parts(np.zeros((3000, 2)), np.zeros(3000), np.zeros(3000), np.zeros(3000))
    assert len(parts.centre) == PARTS * 3000  # barrel, head and four legs: not one ellipsoid
    feet = parts.centre[:, 2] - parts.axes[:, 2]
    assert feet.min() < 0.0 < feet.max()  # legs reach the ground, the barrel does not


def test_point_of_balance_drives_forward_from_behind_and_back_from_ahead() -> None:
    class One:  # a cow at the origin heading +x, shoulder 0.4 m ahead of its centre
        xy = np.zeros((1, 2))
        yaw = np.zeros(1)
        zone_scale = np.ones(1)

        def shoulder(self) -> np.ndarray:
            return np.array([[0.4, 0.0]])

    resp = PointOfBalanceResponse()
    still = np.zeros(2)
    behind = resp.respond(One(), np.array([-3.0, 1.0]), still, 6.5)[0]
    ahead = resp.respond(One(), np.array([3.0, 1.0]), still, 6.5)[0]
    beside = resp.respond(One(), np.array([0.4, 3.0]), still, 6.5)[0]
    assert behind[0] > 0 and behind[1] < 0  # handler behind the shoulder: forward (and a little away)
    assert ahead[0] < 0 and ahead[1] < 0  # ahead of it: backs up, away
    assert abs(beside[0]) < 0.05 and beside[1] < 0  # at the shoulder: straight sideways, away
    d = np.hypot(3.0, 1.0)  # |v| = v0 * (1 - d / zone) * 0.4 for a still robot
    assert np.linalg.norm(behind) == pytest.approx(1.6 * (1 - d / 6.5) * 0.4)
    assert not resp.respond(One(), np.array([-7.0, 0.0]), still, 6.5).any()  # outside the flight zone: nothing
    driving = resp.respond(One(), np.array([-3.0, 1.0]), np.array([1.0, -1 / 3]), 6.5)[0]
    assert np.linalg.norm(driving) > np.linalg.norm(behind)  # a robot driving at it presses harder


def test_response_strength_scales_the_response_and_zero_ignores_the_robot() -> None:
    def herd_after(strength: float, waypoints: list[tuple[float, float]]) -> np.ndarray:
        w = make_world(HerdConfig(n_cows=12, seed=4, herd_radius_m=8.0, response_strength=strength,
                                  waypoints=waypoints))
        for _ in range(500):
            w.step(0.02)
        return w.herd.xy

    through, away = [(-10.0, 0.0), (10.0, 0.0)], [(40.0, 40.0), (45.0, 40.0)]
    assert np.array_equal(herd_after(0.0, through), herd_after(0.0, away))  # same noise, no response
    moved = np.abs(herd_after(1.0, through) - herd_after(1.0, away)).max()
    assert moved > 0.5
    assert np.abs(herd_after(2.0, through) - herd_after(2.0, away)).max() > moved
    with pytest.raises(TrajkitError, match="response-strength"):
        HerdConfig(response_strength=-1.0).check()
    r = CliRunner().invoke(main, ["simulate", "herd", "--out", "x.bag", "--response-strength", "-2"])
    assert r.exit_code == 2 and "response-strength" in r.output


def test_herd_grazes_walks_and_follows() -> None:
    w = make_world(HerdConfig(n_cows=40, seed=1, response="none"))
    h = w.herd
    walking, mum = [], []
    calves = np.flatnonzero(h.mother >= 0)
    for k in range(3000):
        w.step(0.02)
        if k % 25 == 0:
            walking.append(h.walking.copy())
            mum.append(np.linalg.norm(h.xy[calves] - h.xy[h.mother[calves]], axis=1))
    walking = np.array(walking)
    assert 0.02 < walking.mean() < 0.5  # stop-and-go: mostly grazing, some walking bouts
    assert (walking[1:] != walking[:-1]).any(axis=0).mean() > 0.3  # many animals switch mode in a minute
    assert len(calves) and np.median(mum) < 4.0  # calves stay by their mother
    speed = np.linalg.norm(h.vel, axis=1)
    assert speed[~h.walking].mean() < speed[h.walking].mean()
    twin = copy.deepcopy(w)  # a copy is an independent identical world (random streams included)
    for _ in range(50):
        w.step(0.02)
        twin.step(0.02)
    assert np.array_equal(w.herd.xy, twin.herd.xy)
    twin.step(0.02)
    assert not np.array_equal(w.herd.xy, twin.herd.xy)


def test_lidar_lets_animals_hide_each_other() -> None:
    cfg = HerdConfig(n_bumps=0, slope=(0.0, 0.0))
    terrain = Terrain(np.random.default_rng(0), cfg)
    lidar = Lidar(cfg)
    axes = np.array([[0.8, 0.3, 0.35]] * 3)
    # a body 6 m ahead, a same-sized one straight behind it at 12 m, and one off to the side
    prims = Primitives(np.array([[6.0, 0.0, 0.95], [12.0, 0.0, 0.95], [0.0, 8.0, 0.95]]), np.full(3, np.pi / 2),
                       axes, np.arange(3))
    t = poses.se3(np.eye(3), np.array([0.0, 0.0, 1.0]))
    _, _, seen, free = lidar.scan(t, terrain, prims, 3, np.random.default_rng(0))
    assert seen[1] == 0 < free[1]  # fully hidden behind the first
    assert seen[0] == free[0] > 20 and seen[2] == free[2] > 10
    alone = Primitives(prims.centre[1:2], prims.yaw[1:2], axes[1:2], np.zeros(1, int))
    pts, _, seen1, _ = lidar.scan(t, terrain, alone, 1, np.random.default_rng(0))
    assert seen1[0] == free[1]  # alone, it gives the returns it was hidden from
    ground = pts[np.isfinite(pts[:, 0]) & (np.abs(pts[:, 2] + 1.0) < 0.1)]
    assert len(ground) > 5000 and np.abs(ground[:, 2] + 1.0).mean() < 0.03  # flat ground 1 m below the sensor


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
