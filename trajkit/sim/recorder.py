"""The herd bag recorder: runs the world and its sensors at the odometry rate and writes every message (tf_static,
odometry, LiDAR, camera, ground truth) into a ROS1/ROS2 bag atomically; `simulate_herd` is the entry point."""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from trajkit.core.progress import progress
from trajkit.robot import poses
from trajkit.robot.bags import BagWriter, header, make, xyz_to_cloud
from trajkit.sim.bodies import Primitives
from trajkit.sim.camera import D_CAMERA, IMAGE_H, IMAGE_W, K_CAMERA, Detection, camera_detections
from trajkit.sim.lidar import Lidar
from trajkit.sim.world import (
    T_BASE_CAMERA,
    T_BASE_LIDAR,
    T_CAMERA_OPTICAL,
    Herd,
    HerdConfig,
    ResponseModel,
    Terrain,
    WorldObject,
    make_world,
    robot_pose,
    static_primitives,
)

T0_NS = 1_700_000_000 * 1_000_000_000
"""Bag clock at simulation time 0 (an arbitrary epoch, as in a real recording)."""

TOPICS = {
    "cloud": "/velodyne_points",
    "detections": "/camera/detections",
    "camera_info": "/camera/camera_info",
    "odom": "/odom",
    "tf_static": "/tf_static",
    "truth_objects": "/truth/objects",
    "truth_robot": "/truth/robot",
}
FRAMES = {"odom": "odom", "base": "base_link", "lidar": "velodyne", "camera": "camera_link",
          "optical": "camera_optical_frame"}

CLOUD_LAYOUT = [("x", 0), ("y", 4), ("z", 8), ("intensity", 16), ("ring", 20)]
"""PointCloud2 record layout written by the simulator: padded (bytes 12-15 unused) like many drivers."""
CLOUD_POINT_STEP = 24


# --- messages -----------------------------------------------------------------------------------------------------


def _pose_msg(ts: Any, t: np.ndarray, yaw: float | None = None) -> Any:
    """A Pose from the 4x4 `t`; with `yaw`, `t`'s rotation is that yaw about z (its quaternion written directly)."""
    q = poses.to_quat(t) if yaw is None else np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    point = make(ts, "geometry_msgs/msg/Point", x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3]))
    quat = make(ts, "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
    return make(ts, "geometry_msgs/msg/Pose", position=point, orientation=quat)


def _odom_msg(ts: Any, stamp: int, t: np.ndarray, vel: np.ndarray, yaw_rate: float) -> Any:
    cov = np.zeros(36)
    cov[[0, 7, 14, 21, 28, 35]] = 1e-4
    v3 = "geometry_msgs/msg/Vector3"
    twist = make(ts, "geometry_msgs/msg/Twist", linear=make(ts, v3, x=float(np.hypot(*vel)), y=0.0, z=0.0),
                 angular=make(ts, v3, x=0.0, y=0.0, z=float(yaw_rate)))
    return make(
        ts, "nav_msgs/msg/Odometry", header=header(ts, stamp, FRAMES["odom"]), child_frame_id=FRAMES["base"],
        pose=make(ts, "geometry_msgs/msg/PoseWithCovariance", pose=_pose_msg(ts, t), covariance=cov),
        twist=make(ts, "geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=cov),
    )


def _tf_static(ts: Any, stamp: int) -> Any:
    items = [(FRAMES["base"], FRAMES["lidar"], T_BASE_LIDAR), (FRAMES["base"], FRAMES["camera"], T_BASE_CAMERA),
             (FRAMES["camera"], FRAMES["optical"], T_CAMERA_OPTICAL)]
    out = []
    for parent, child, t in items:
        q = poses.to_quat(t)
        v = make(ts, "geometry_msgs/msg/Vector3", x=float(t[0, 3]), y=float(t[1, 3]), z=float(t[2, 3]))
        tr = make(ts, "geometry_msgs/msg/Transform", translation=v,
                  rotation=make(ts, "geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                w=float(q[3])))
        out.append(make(ts, "geometry_msgs/msg/TransformStamped", header=header(ts, stamp, parent),
                        child_frame_id=child, transform=tr))
    return make(ts, "tf2_msgs/msg/TFMessage", transforms=out)


def _camera_info(ts: Any, stamp: int) -> Any:
    p = np.zeros((3, 4))
    p[:, :3] = K_CAMERA
    roi = make(ts, "sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return make(ts, "sensor_msgs/msg/CameraInfo", header=header(ts, stamp, FRAMES["optical"]), height=IMAGE_H,
                width=IMAGE_W, distortion_model="plumb_bob", d=D_CAMERA.copy(), k=K_CAMERA.reshape(-1).copy(),
                r=np.eye(3).reshape(-1), p=p.reshape(-1), binning_x=0, binning_y=0, roi=roi)


def _hypothesis(ts: Any, cls: str, score: float, pose: Any) -> Any:
    cov = np.zeros(36)
    return make(ts, "vision_msgs/msg/ObjectHypothesisWithPose",
                hypothesis=make(ts, "vision_msgs/msg/ObjectHypothesis", class_id=cls, score=score),
                pose=make(ts, "geometry_msgs/msg/PoseWithCovariance", pose=pose, covariance=cov))


def _detections_msg(ts: Any, stamp: int, dets: list[Detection]) -> Any:
    hdr = header(ts, stamp, FRAMES["optical"])
    ident = _pose_msg(ts, np.eye(4))
    out = []
    for k, (box, cls, score) in enumerate(dets):
        centre = make(ts, "vision_msgs/msg/Pose2D",
                      position=make(ts, "vision_msgs/msg/Point2D", x=float((box[0] + box[2]) / 2),
                                    y=float((box[1] + box[3]) / 2)), theta=0.0)
        bbox = make(ts, "vision_msgs/msg/BoundingBox2D", center=centre, size_x=float(box[2] - box[0]),
                    size_y=float(box[3] - box[1]))
        out.append(make(ts, "vision_msgs/msg/Detection2D", header=hdr, results=[_hypothesis(ts, cls, score, ident)],
                        bbox=bbox, id=str(k)))
    return make(ts, "vision_msgs/msg/Detection2DArray", header=hdr, detections=out)


def _truth_msg(ts: Any, stamp: int, objects: list[WorldObject], returns: np.ndarray, unoccluded: np.ndarray,
               kinds: list[tuple[str, float]]) -> Any:
    """Truth of every object: bbox = its pose and (barrel's) size; results[0] = (class, 1.0); results[1] =
    ("lidar_returns", number of LiDAR returns the object gave in this scan), so an evaluation can tell occluded
    objects from visible ones; results[2] = ("lidar_unoccluded", the returns it would have given with no other
    object in the way); results[3] = ("body:<cow|calf|large|tree|trough>", nose-to-tail length in m)."""
    hdr = header(ts, stamp, FRAMES["odom"])
    out = []
    for (ident, cls, centre, yaw, axes), n_ret, n_free, (kind, length) in zip(objects, returns, unoccluded, kinds,
                                                                              strict=True):
        t = np.eye(4)
        t[:3, 3] = centre
        pose = _pose_msg(ts, t, yaw)
        bbox = make(ts, "vision_msgs/msg/BoundingBox3D", center=pose,
                    size=make(ts, "geometry_msgs/msg/Vector3", x=float(2 * axes[0]), y=float(2 * axes[1]),
                              z=float(2 * axes[2])))
        results = [_hypothesis(ts, cls, 1.0, pose), _hypothesis(ts, "lidar_returns", float(n_ret), pose),
                   _hypothesis(ts, "lidar_unoccluded", float(n_free), pose),
                   _hypothesis(ts, f"body:{kind}", float(length), pose)]
        out.append(make(ts, "vision_msgs/msg/Detection3D", header=hdr, results=results, bbox=bbox, id=ident))
    return make(ts, "vision_msgs/msg/Detection3DArray", header=hdr, detections=out)


# --- recording ----------------------------------------------------------------------------------------------------


def _write_scan(bag: BagWriter, stamp: int, t_wb: np.ndarray, lidar: Lidar, terrain: Terrain, herd: Herd,
                statics: list[WorldObject], rng: np.random.Generator, hidden: dict[str, int]) -> None:
    """One LiDAR sweep from the base pose `t_wb`: the truth of every object (with its returns), then the cloud;
    `hidden` counts the cows within 15 m that are partly hidden, fully hidden, or give fewer than 10 returns."""
    ts = bag.ts
    objects = herd.objects(terrain) + statics
    prims = Primitives.concat([herd.primitives(terrain), static_primitives(statics)], [0, herd.n])
    pts, inten, seen, free = lidar.scan(t_wb @ T_BASE_LIDAR, terrain, prims, len(objects), rng)
    near = (np.linalg.norm(herd.xy - t_wb[:2, 3], axis=1) <= 15.0) & (free[:herd.n] > 0)
    ret, unocc = seen[:herd.n][near], free[:herd.n][near]
    hidden["cow_scans"] += int(near.sum())
    hidden["partly_hidden"] += int(((ret > 0) & (ret < 0.9 * unocc)).sum())
    hidden["fully_hidden"] += int((ret == 0).sum())
    hidden["under_10_returns"] += int((ret < 10).sum())
    kinds = [(str(k), float(n)) for k, n in zip(herd.bodies.kind, herd.bodies.length, strict=True)] + \
        [(s[1], float(2 * s[4][0])) for s in statics]
    bag.write(TOPICS["truth_objects"], "vision_msgs/msg/Detection3DArray", stamp,
              _truth_msg(ts, stamp, objects, seen, free, kinds))
    ring = np.repeat(np.arange(lidar.elev.size, dtype=np.uint16), lidar.az.size)
    msg = xyz_to_cloud(ts, header(ts, stamp, FRAMES["lidar"]),
                       {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": inten, "ring": ring},
                       CLOUD_LAYOUT, CLOUD_POINT_STEP, height=lidar.elev.size)
    bag.write(TOPICS["cloud"], "sensor_msgs/msg/PointCloud2", stamp, msg)


def _write_camera(bag: BagWriter, stamp: int, t_wb: np.ndarray, herd: Herd, terrain: Terrain, cfg: HerdConfig,
                  rng: np.random.Generator) -> int:
    """One camera frame from the base pose `t_wb`: CameraInfo and the detections; returns how many were written."""
    ts = bag.ts
    dets = camera_detections(t_wb @ T_BASE_CAMERA @ T_CAMERA_OPTICAL, herd, terrain, cfg, rng)
    bag.write(TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo", stamp, _camera_info(ts, stamp))
    bag.write(TOPICS["detections"], "vision_msgs/msg/Detection2DArray", stamp, _detections_msg(ts, stamp, dets))
    return len(dets)


def simulate_herd(cfg: HerdConfig, out: str | Path, fmt: str = "ros1", storage: str = "mcap",
                  response: ResponseModel | None = None) -> dict[str, Any]:
    """Run the simulation and record the bag at `out` atomically; return a summary: message counts, `occlusion`
    (cow-scan pairs within 15 m of the robot with a body in the LiDAR's view, and how many of them were partly
    hidden by other objects (< 90 % of their unoccluded returns), fully hidden (none), or gave < 10 returns), and
    the settings. `storage` (mcap, sqlite3) is the ROS2 storage plugin, not read for a ROS1 bag."""
    world = make_world(cfg, response)
    terrain, statics, herd, robot, sensor_rng = world.terrain, world.statics, world.herd, world.robot, world.sensor_rng
    lidar = Lidar(cfg)
    dt = 1.0 / cfg.odom_hz
    per_scan = round(cfg.odom_hz / cfg.lidar_hz)
    per_cam = round(cfg.odom_hz / cfg.camera_hz)
    cam_offset = max(1, per_cam // 2 - 1)
    n_steps = int(round(cfg.duration_s * cfg.odom_hz))
    counts = {"scans": 0, "detections": 0, "odometry": 0}
    hidden = {"cow_scans": 0, "partly_hidden": 0, "fully_hidden": 0, "under_10_returns": 0}
    with BagWriter(out, fmt=fmt, storage=storage) as bag:
        ts = bag.ts
        bag.write(TOPICS["tf_static"], "tf2_msgs/msg/TFMessage", T0_NS, _tf_static(ts, T0_NS), latching=True)
        prev_yaw = robot.yaw
        for i in progress(range(n_steps + 1), desc="simulate herd"):
            if i > 0:
                world.step(dt)
            stamp = T0_NS + round(i * dt * 1e9)
            t_wb = robot_pose(terrain, robot.xy, robot.yaw)
            yaw_rate = ((robot.yaw - prev_yaw + math.pi) % (2 * math.pi) - math.pi) / dt
            prev_yaw = robot.yaw
            noisy = t_wb.copy()
            noisy[:2, 3] += sensor_rng.normal(0, cfg.odom_noise_m, size=2)
            noisy[:3, :3] = Rotation.from_rotvec(sensor_rng.normal(0, cfg.odom_noise_rad, 3)).as_matrix() @ t_wb[:3, :3]
            bag.write(TOPICS["odom"], "nav_msgs/msg/Odometry", stamp, _odom_msg(ts, stamp, noisy, robot.vel, yaw_rate))
            bag.write(TOPICS["truth_robot"], "nav_msgs/msg/Odometry", stamp,
                      _odom_msg(ts, stamp, t_wb, robot.vel, yaw_rate))
            counts["odometry"] += 1
            if i > 0 and i % per_scan == 0 and i < n_steps:
                _write_scan(bag, stamp, t_wb, lidar, terrain, herd, statics, sensor_rng, hidden)
                counts["scans"] += 1
            if i % per_cam == cam_offset and i < n_steps:
                counts["detections"] += _write_camera(bag, stamp, t_wb, herd, terrain, cfg, sensor_rng)
    return {"bag": str(out), "format": fmt, **counts, "occlusion": hidden, "config": asdict(cfg)}
