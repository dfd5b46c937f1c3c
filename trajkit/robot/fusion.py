"""The ARATH pipeline: a robot's LiDAR + camera bag -> tracked animals in the world frame -> the shared stages.

Per scan: crop and remove the robot's body (base frame), rotate into a gravity-aligned local frame with the
odometry pose interpolated to the scan stamp, ground extraction, clustering, centres, projection of clusters
into the camera (tf extrinsics, CameraInfo intrinsics, pose at the detection's stamp) and association of the
nearest-in-time detections, then a Kalman/Hungarian tracker in the world frame with class voting. The robot is
written from odometry as the controlled agent. Spec: pipelines/arath.toml.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from trajkit.core import resources
from trajkit.core.config import STRICT, parse
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_path, publish_files, read_toml
from trajkit.core.progress import progress
from trajkit.robot import poses
from trajkit.robot.bags import BagReader, cloud_to_xyz, scene_name, stamp_ns
from trajkit.robot.bags import field as msg_field
from trajkit.robot.perception import (
    PerceptionSettings,
    associate,
    cluster,
    crop,
    obstacles,
    project_boxes,
    shape_classes,
    summarise,
)
from trajkit.robot.tracking import UNKNOWN, Tracker, TrackerSettings
from trajkit.table.schema import AGENT_TYPES, TrackTable, write_table
from trajkit.table.stages import StageSettings, build_table

DATASET = "arath"
ROBOT_ID = 0
SCAN_RATE_DIR = "scan_rate"
STAGE_NAMES = ("read", "decode", "crop", "ground", "cluster", "centres", "associate", "track")


@dataclass
class Topics:
    """Topic names read from the bag."""

    __pydantic_config__ = STRICT

    cloud: str = "/velodyne_points"
    detections: str = "/camera/detections"
    camera_info: str = "/camera/camera_info"
    odometry: str = "/odom"
    tf_static: str = "/tf_static"
    truth_objects: str = "/truth/objects"
    truth_robot: str = "/truth/robot"


@dataclass
class FuseSpec:
    """A parsed pipelines/arath.toml."""

    topics: Topics = field(default_factory=Topics)
    perception: PerceptionSettings = field(default_factory=PerceptionSettings)
    tracking: TrackerSettings = field(default_factory=TrackerSettings)
    stages: StageSettings = field(default_factory=StageSettings)
    class_map: dict[str, str] = field(default_factory=lambda: {"cow": "cow"})
    skip_empty_scans: bool = False


@dataclass
class FusePipeline:
    """The [pipeline] table of an ARATH spec."""

    __pydantic_config__ = STRICT

    skip_empty_scans: bool = False


SPEC_TABLES = ("pipeline", "topics", "perception", "tracking", "classes", "stages")


def load_spec(path: str | os.PathLike | None = None) -> FuseSpec:
    """Read an ARATH pipeline spec (TOML, default the packaged pipelines/arath.toml), every table typed
    (trajkit.core.config); missing tables keep their defaults; a problem names the file, the table and the key."""
    p = Path(path) if path is not None else resources.packaged("pipelines", "arath")
    raw = read_toml(p, "pipeline spec")
    unknown = sorted(set(raw) - set(SPEC_TABLES))
    if unknown:
        raise TrajkitError(f"{p}: unknown table(s) {unknown}; known: {', '.join(SPEC_TABLES)}")
    src = str(p)
    spec = FuseSpec(
        topics=parse(Topics, raw.get("topics"), src, "topics"),
        perception=parse(PerceptionSettings, raw.get("perception"), src, "perception"),
        tracking=parse(TrackerSettings, raw.get("tracking"), src, "tracking"),
        stages=parse(StageSettings, raw.get("stages"), src, "stages"),
        class_map=parse(dict[str, str], raw.get("classes", {"cow": "cow"}), src, "classes"),
        skip_empty_scans=parse(FusePipeline, raw.get("pipeline"), src, "pipeline").skip_empty_scans,
    )
    bad = sorted(v for v in spec.class_map.values() if v not in AGENT_TYPES)
    if bad:
        raise TrajkitError(f"{p}: [classes] unknown agent type(s) {bad}; known: {', '.join(AGENT_TYPES)}")
    for table, settings in (("perception", spec.perception), ("tracking", spec.tracking), ("stages", spec.stages)):
        try:
            settings.check()
        except TrajkitError as e:
            raise TrajkitError(f"{p}: [{table}] {e}") from None
    return spec


def _transform(tr: Any) -> np.ndarray:
    t, q = tr.translation, tr.rotation
    return poses.from_quat(np.array([q.x, q.y, q.z, q.w]), np.array([t.x, t.y, t.z]))


def _pose(p: Any) -> tuple[np.ndarray, np.ndarray]:
    return np.array([p.position.x, p.position.y, p.position.z]), np.array(
        [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])


def _check_order(stamps: list[int], topic: str, bag: Path) -> None:
    if len(stamps) > 1:
        d = np.diff(np.asarray(stamps, np.int64))
        if (d <= 0).any():
            i = int(np.argmax(d <= 0)) + 1
            raise TrajkitError(
                f"{bag}: topic {topic}: messages out of order at message {i} "
                f"(header stamp {stamps[i] / 1e9:.6f} s after {stamps[i - 1] / 1e9:.6f} s)"
            )


@dataclass
class Detections:
    """All 2D detections of the bag: stamps (F,), and per frame boxes (M, 4) and class names."""

    stamps: np.ndarray
    boxes: list[np.ndarray]
    classes: list[list[str]]

    def nearest(self, stamp: int, tol_s: float) -> int:
        """Index of the detection frame nearest to `stamp` within `tol_s`, or -1."""
        if len(self.stamps) == 0:
            return -1
        i = int(np.searchsorted(self.stamps, stamp))
        best, bd = -1, tol_s * 1e9
        for j in (i - 1, i):
            if 0 <= j < len(self.stamps) and abs(int(self.stamps[j]) - stamp) <= bd:
                best, bd = j, abs(int(self.stamps[j]) - stamp)
        return best


def _detection(det: Any) -> tuple[np.ndarray, str]:
    c = det.bbox.center
    cx, cy = (c.position.x, c.position.y) if hasattr(c, "position") else (c.x, c.y)
    w, h = det.bbox.size_x, det.bbox.size_y
    cls = "unknown"
    if det.results:
        best = max(det.results, key=lambda r: r.hypothesis.score if hasattr(r, "hypothesis") else r.score)
        cls = str(best.hypothesis.class_id) if hasattr(best, "hypothesis") else str(best.id)
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]), cls


@dataclass
class Context:
    """What the first pass over the bag yields: transforms, intrinsics, odometry, detections."""

    base: str
    lidar_frame: str
    optical_frame: str
    t_base_lidar: np.ndarray
    t_base_optical: np.ndarray
    k: np.ndarray
    d: np.ndarray
    width: int
    height: int
    odom: poses.PoseTrack
    odom_xy: np.ndarray
    dets: Detections


def read_context(reader: BagReader, spec: FuseSpec) -> Context:
    """First pass: tf_static, the first CameraInfo, all odometry and detections, checked for order and tf."""
    tp = spec.topics
    reader.require(tp.cloud, "point cloud", ("sensor_msgs/msg/PointCloud2",))
    reader.require(tp.odometry, "odometry", ("nav_msgs/msg/Odometry",))
    reader.require(tp.tf_static, "static transform", ("tf2_msgs/msg/TFMessage",))
    reader.require(tp.camera_info, "camera info", ("sensor_msgs/msg/CameraInfo",))
    reader.require(tp.detections, "2D detection", ("vision_msgs/msg/Detection2DArray",))
    tree = poses.TfTree()
    info = None
    o_st: list[int] = []
    o_xyz: list[np.ndarray] = []
    o_q: list[np.ndarray] = []
    base = None
    d_st: list[int] = []
    d_boxes: list[np.ndarray] = []
    d_cls: list[list[str]] = []
    optical = None
    lidar_frame = None
    for topic, _, msg in reader.messages([tp.tf_static, tp.camera_info, tp.odometry, tp.detections]):
        if topic == tp.tf_static:
            for tr in msg.transforms:
                tree.add(tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"), _transform(tr.transform))
        elif topic == tp.odometry:
            o_st.append(stamp_ns(msg.header))
            xyz, q = _pose(msg.pose.pose)
            o_xyz.append(xyz)
            o_q.append(q)
            base = base or msg.child_frame_id.lstrip("/")
        elif topic == tp.camera_info:
            if info is None:
                info = msg
                optical = msg.header.frame_id.lstrip("/")
        else:
            d_st.append(stamp_ns(msg.header))
            optical = optical or msg.header.frame_id.lstrip("/")
            parsed = [_detection(d) for d in msg.detections]
            d_boxes.append(np.array([b for b, _ in parsed]).reshape(-1, 4))
            d_cls.append([c for _, c in parsed])
    if info is None:
        raise TrajkitError(f"{reader.path}: topic {tp.camera_info} holds no messages")
    if not o_st:
        raise TrajkitError(f"{reader.path}: topic {tp.odometry} holds no messages")
    _check_order(o_st, tp.odometry, reader.path)
    _check_order(d_st, tp.detections, reader.path)
    # the cloud's frame: from its first message
    for _, _, msg in reader.messages([tp.cloud]):
        lidar_frame = msg.header.frame_id.lstrip("/")
        break
    if lidar_frame is None:
        raise TrajkitError(f"{reader.path}: topic {tp.cloud} holds no messages")
    assert base is not None and optical is not None
    t_lidar_optical = tree.lookup(lidar_frame, optical)  # the camera-LiDAR link the fusion rests on
    t_base_lidar = tree.lookup(base, lidar_frame)
    t_base_optical = t_base_lidar @ t_lidar_optical
    k = np.asarray(msg_field(info, "k"), np.float64).reshape(3, 3)
    dist = np.asarray(msg_field(info, "d"), np.float64)
    if not np.isfinite(k).all() or k[0, 0] <= 0:
        raise TrajkitError(f"{reader.path}: topic {tp.camera_info}: camera matrix K is not valid ({k.ravel()})")
    odom = poses.PoseTrack(np.array(o_st, np.int64), np.array(o_xyz), np.array(o_q),
                           source=f"{reader.path}: {tp.odometry}")
    dets = Detections(np.array(d_st, np.int64), d_boxes, d_cls)
    return Context(base, lidar_frame, optical, t_base_lidar, t_base_optical, k, dist if dist.size else np.zeros(5),
                   int(info.width), int(info.height), odom, np.array(o_xyz)[:, :2], dets)


@dataclass
class FuseResult:
    """What fusing a bag produced: world-frame tracks for the stages, scan-rate tracks, metadata and timings."""

    scene: str
    tracks: pd.DataFrame
    scan_tracks: pd.DataFrame
    meta: dict[str, Any]
    timings: dict[str, float]
    n_scans: int
    n_points: int


def fuse_bag(bag: str | os.PathLike, spec: FuseSpec | None = None, max_scans: int | None = None,
             show_progress: bool = True) -> FuseResult:
    """Run the perception and tracking over every scan of `bag` (a bar on a terminal unless `show_progress` is
    False); nothing is written here. Steps: the bag's context (read_context), the scan loop (_Scans), then the
    tracks as tables (_track_tables) and the metadata."""
    spec = spec or load_spec()
    bag = Path(bag)
    with BagReader(bag) as reader:
        scans = _Scans(bag, spec, read_context(reader, spec), Tracker(spec.tracking))
        scans.run(reader, max_scans, show_progress)
    if scans.n_scans == 0:
        raise TrajkitError(f"{bag}: topic {spec.topics.cloud}: no non-empty scans to process")
    ctx, scene = scans.ctx, scene_name(bag)
    t0_ns = int(ctx.odom.stamps_ns[0])
    tracks, scan_tracks, dropped, written = _track_tables(scans.tracker, ctx, spec, scene, t0_ns)
    meta = {
        "dataset": DATASET,
        "source": {"bag": str(bag), "topics": asdict(spec.topics), "t0_ns": t0_ns},
        "frames": {"base": ctx.base, "lidar": ctx.lidar_frame, "camera": ctx.optical_frame, "world": "odometry"},
        "transforms": {"base_lidar": ctx.t_base_lidar.round(9).tolist(),
                       "base_camera": ctx.t_base_optical.round(9).tolist()},
        "perception": asdict(spec.perception),
        "tracking": asdict(spec.tracking),
        "counts": {"scans": scans.n_scans, "empty_scans": scans.n_empty, "points": scans.n_points,
                   "associations": scans.n_assoc, "confirmed_tracks": len(scans.tracker.tracks()),
                   "written_tracks": written},
        "dropped": {"tracks_by_class": dropped},
    }
    return FuseResult(scene, tracks, scan_tracks, meta, scans.timings, scans.n_scans, scans.n_points)


@dataclass
class _Scans:
    """fuse_bag's scan loop: each scan read and checked, cropped and rotated into the local frame, ground, clusters,
    their centres, the camera's classes, one tracker step; with the counts and the time of each stage
    (STAGE_NAMES)."""

    bag: Path
    spec: FuseSpec
    ctx: Context
    tracker: Tracker
    timings: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGE_NAMES, 0.0))
    n_scans: int = 0
    n_points: int = 0
    n_assoc: int = 0
    n_empty: int = 0
    last_stamp: int | None = None

    def run(self, reader: BagReader, max_scans: int | None, show_progress: bool) -> None:
        """Every scan of the cloud topic (the first `max_scans` non-empty ones)."""
        it = reader.messages([self.spec.topics.cloud])
        scans = range(reader.counts.get(self.spec.topics.cloud, 0))
        for i in progress(scans, desc="fuse-lidar") if show_progress else scans:
            t0 = time.perf_counter()
            try:
                _, _, msg = next(it)
            except StopIteration:
                break
            marks = [t0, time.perf_counter()]
            stamp, xyz = self._decoded(i, msg)
            marks.append(time.perf_counter())
            if len(xyz) == 0:
                self._empty(i, stamp)
                continue
            self._scan(stamp, xyz, marks)
            for name, a, b in zip(STAGE_NAMES, marks[:-1], marks[1:], strict=True):
                self.timings[name] += b - a
            if max_scans is not None and self.n_scans >= max_scans:
                break

    def _decoded(self, i: int, msg: Any) -> tuple[int, np.ndarray]:
        """Scan i's stamp (checked in order and covered by the odometry) and its finite points."""
        cloud = self.spec.topics.cloud
        stamp = stamp_ns(msg.header)
        if self.last_stamp is not None and stamp <= self.last_stamp:
            raise TrajkitError(
                f"{self.bag}: topic {cloud}: messages out of order at message {i} "
                f"(header stamp {stamp / 1e9:.6f} s after {self.last_stamp / 1e9:.6f} s)"
            )
        self.last_stamp = stamp
        if not self.ctx.odom.covers(stamp):
            self.ctx.odom.check_covers(np.array([stamp]), f"{cloud} scan {i} (stamp {stamp / 1e9:.6f} s):")
        return stamp, cloud_to_xyz(msg, f"{self.bag}: topic {cloud} message {i}")

    def _empty(self, i: int, stamp: int) -> None:
        """A scan with no finite points: refused, or (skip_empty_scans) a tracker step with no detections."""
        self.n_empty += 1
        if not self.spec.skip_empty_scans:
            raise TrajkitError(
                f"{self.bag}: topic {self.spec.topics.cloud}: scan {i} at stamp {stamp / 1e9:.6f} s is empty (no "
                "finite points); set skip_empty_scans = true in the spec's [pipeline] table to skip such scans"
            )
        self.tracker.step(stamp, np.zeros((0, 2)), [])

    def _scan(self, stamp: int, xyz: np.ndarray, marks: list[float]) -> None:
        """One non-empty scan through the perception and the tracker; appends the end of each stage to `marks`."""
        ps, ctx = self.spec.perception, self.ctx
        self.n_scans += 1
        self.n_points += len(xyz)
        pb = poses.apply(ctx.t_base_lidar, xyz)
        pb = pb[crop(pb, ps)]
        t_wb = ctx.odom.at(np.array([stamp]))[0]
        local = pb @ t_wb[:3, :3].T
        marks.append(time.perf_counter())
        obst, h = obstacles(local, ps)
        marks.append(time.perf_counter())
        op, oh = local[obst], h[obst]
        labels, sel = cluster(op, ps)
        marks.append(time.perf_counter())
        sensor_local = (t_wb[:3, :3] @ ctx.t_base_lidar[:3, 3])[:2]
        cl = summarise(labels, op[sel], oh[sel], sensor_local, ps)
        marks.append(time.perf_counter())
        classes, none_votes = self._camera_classes(cl, stamp, t_wb)
        marks.append(time.perf_counter())
        # weak votes: the LiDAR shape prior, and "unknown" for a cluster the camera saw but detected nothing on
        weak = shape_classes(cl, ps)
        weights = np.where(none_votes, ps.no_detection_vote_weight, ps.shape_vote_weight)
        weak = [UNKNOWN if nv else w for nv, w in zip(none_votes, weak, strict=True)]
        self.tracker.step(stamp, cl.centre + t_wb[:2, 3], classes, weak, weights, sensor_xy=t_wb[:2, 3] + sensor_local)
        marks.append(time.perf_counter())

    def _camera_classes(self, cl: Any, stamp: int, t_wb: np.ndarray) -> tuple[list[str | None], np.ndarray]:
        """The class of each cluster from the nearest-in-time detections (None where none matched), and which
        clusters the camera saw but detected nothing on."""
        ps, ctx = self.spec.perception, self.ctx
        classes: list[str | None] = [None] * len(cl)
        none_votes = np.zeros(len(cl), bool)
        j = ctx.dets.nearest(stamp, ps.detection_tolerance_s)
        if j >= 0 and len(cl) and len(ctx.dets.boxes[j]):
            t_wb_det = ctx.odom.at(ctx.dets.stamps[j : j + 1])[0] if ctx.odom.covers(ctx.dets.stamps[j]) else t_wb
            # local(scan) -> world -> optical at the detection's stamp
            t_world_local = poses.se3(np.eye(3), t_wb[:3, 3])
            t_opt_local = poses.inv(t_wb_det @ ctx.t_base_optical) @ t_world_local
            boxes, inview = project_boxes(cl, t_opt_local, ctx.k, ctx.d, ctx.width, ctx.height)
            match = associate(boxes, inview, ctx.dets.boxes[j], ps.assoc_min_score)
            for c in np.flatnonzero(match >= 0):
                classes[c] = ctx.dets.classes[j][match[c]]
            none_votes = inview & (match < 0)
            self.n_assoc += int((match >= 0).sum())
        return classes, none_votes


def _track_tables(tracker: Tracker, ctx: Context, spec: FuseSpec, scene: str, t0_ns: int
                  ) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, int], int]:
    """The confirmed tracks while within output_radius_m of the robot: (world-frame tracks for the stages, the
    robot from odometry as the controlled agent among them; scan-rate tracks; tracks dropped by class; the number
    of tracks written)."""
    rows_scan = []
    rows = []
    dropped: dict[str, int] = {}
    aid = ROBOT_ID + 1
    for trk in tracker.tracks():
        label = trk.label
        hist = np.array(trk.history, dtype=np.float64).reshape(-1, 3)
        st = np.array([h[0] for h in trk.history], np.int64)
        rob = ctx.odom.at(st)[:, :2, 3]
        near = np.hypot(hist[:, 1] - rob[:, 0], hist[:, 2] - rob[:, 1]) <= spec.perception.output_radius_m
        if not near.any():
            continue
        hist, st = hist[near], st[near]
        rows_scan.append(pd.DataFrame({"stamp_ns": st, "track_id": trk.tid, "label": label,
                                       "x": hist[:, 1], "y": hist[:, 2]}))
        atype = spec.class_map.get(label)
        if atype is None:
            dropped[label] = dropped.get(label, 0) + 1
            continue
        rows.append(pd.DataFrame({"agent_id": aid, "agent_type": atype, "controlled": False,
                                  "t": (st - t0_ns) / 1e9, "x": hist[:, 1], "y": hist[:, 2]}))
        aid += 1
    rows.append(pd.DataFrame({"agent_id": ROBOT_ID, "agent_type": "robot", "controlled": True,
                              "t": (ctx.odom.stamps_ns - t0_ns) / 1e9, "x": ctx.odom_xy[:, 0], "y": ctx.odom_xy[:, 1]}))
    tracks = pd.concat(rows, ignore_index=True)
    tracks.insert(0, "scene", scene)
    tracks.insert(0, "dataset", DATASET)
    tracks["agent_id"] = tracks["agent_id"].astype(np.int64)
    scan_tracks = (pd.concat(rows_scan, ignore_index=True) if rows_scan else
                   pd.DataFrame({"stamp_ns": np.zeros(0, np.int64), "track_id": np.zeros(0, np.int64),
                                 "label": np.zeros(0, object), "x": np.zeros(0), "y": np.zeros(0)}))
    return tracks, scan_tracks, dropped, aid - ROBOT_ID - 1


def write_outputs(res: FuseResult, out_dir: str | os.PathLike, stages: StageSettings,
                  table: TrackTable | None = None) -> dict[str, Path]:
    """Run the shared stages (unless `table`, their result, is given) and write the canonical table
    `<out>/<scene>.parquet` with its scan-rate tracks `<out>/scan_rate/<scene>.parquet` (for `trajkit
    eval-tracks`) as one unit: both new, or both as they were."""
    table = table if table is not None else build_table(res.tracks, stages, res.meta)
    scan_rel = Path(SCAN_RATE_DIR) / f"{res.scene}.parquet"
    table_rel = Path(f"{res.scene}.parquet")

    def build(stage: Path) -> None:
        """Write both files under `stage`, laid out as in `<out>`."""
        with atomic_path(stage / scan_rel) as tmp:
            pq.write_table(pa.Table.from_pandas(res.scan_tracks, preserve_index=False), tmp, compression="zstd")
        write_table(table, stage / table_rel)

    out = publish_files(out_dir, [scan_rel, table_rel], build)  # the companion first: the main table is the commit
    return {"table": out / table_rel, "scan_tracks": out / scan_rel}


def fuse_lidar(bag: str | os.PathLike, out_dir: str | os.PathLike, spec_path: str | os.PathLike | None = None
               ) -> tuple[FuseResult, dict[str, Path]]:
    """`trajkit fuse-lidar`: fuse one bag and write its outputs; returns the result and the paths written."""
    spec = load_spec(spec_path)
    res = fuse_bag(bag, spec)
    return res, write_outputs(res, out_dir, spec.stages)
