"""ROS1 / ROS2 bags through rosbags: message types (vision_msgs registered from .msg text), atomic writing,
reading with clear errors, and PointCloud2 <-> numpy driven by the message's own field offsets and point_step.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_dir

FORMATS = ("ros1", "ros2")
STORAGES = ("mcap", "sqlite3")

# vision_msgs 4.x (ROS 2) definitions: not in rosbags' built-in stores, so registered from their .msg text.
VISION_MSGS: dict[str, str] = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n",
}

# sensor_msgs/PointField datatypes -> numpy
_POINTFIELD = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_NP_TO_POINTFIELD = {np.dtype(v).str[1:]: k for k, v in _POINTFIELD.items()}


def typestore_for(fmt: str) -> Typestore:
    """The rosbags typestore for a bag format (ROS1 Noetic or ROS2 Humble) with vision_msgs registered."""
    if fmt not in FORMATS:
        raise TrajkitError(f"unknown bag format '{fmt}'; use one of {', '.join(FORMATS)}")
    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    extra = dict(VISION_MSGS)
    if "tf2_msgs/msg/TFMessage" not in ts.types:  # not in rosbags' ROS1 Noetic store
        extra["tf2_msgs/msg/TFMessage"] = "geometry_msgs/TransformStamped[] transforms\n"
    for name, text in extra.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def make(ts: Typestore, msgtype: str, **fields: Any) -> Any:
    """Build a message, matching field names case-insensitively (ROS1 CameraInfo has K, ROS2 has k) and
    filling ROS1-only fields (Header.seq) with zeros."""
    cls = ts.types[msgtype]
    names = [n for n in cls.__dataclass_fields__ if n != "__msgtype__"]
    lower = {n.lower(): n for n in names}
    kw = {lower[k.lower()]: v for k, v in fields.items()}
    for n in names:
        if n not in kw and n == "seq":
            kw[n] = 0
    return cls(**kw)


def header(ts: Typestore, stamp_ns: int, frame_id: str) -> Any:
    """A std_msgs/Header for either ROS version."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    t = ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
    return make(ts, "std_msgs/msg/Header", stamp=t, frame_id=frame_id)


def stamp_ns(hdr: Any) -> int:
    """A header's stamp in integer nanoseconds."""
    return int(hdr.stamp.sec) * 1_000_000_000 + int(hdr.stamp.nanosec)


def scene_name(bag: str | os.PathLike) -> str:
    """The scene a bag records, named after it: a ROS1 bag's file name without `.bag`, a ROS2 bag's folder name.
    Fusion names its output tables by it and the track evaluation finds them by it, so both call this."""
    name = Path(bag).name
    return name[: -len(".bag")] if name.endswith(".bag") else name


def field(msg: Any, name: str) -> Any:
    """Read a field whatever its case in this ROS version (CameraInfo K vs k)."""
    for n in (name, name.upper(), name.lower()):
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(name)


# --- PointCloud2 ---------------------------------------------------------------------------------------------


def cloud_dtype(fields: Iterable[Any], point_step: int, is_bigendian: bool = False) -> np.dtype:
    """The numpy structured dtype of one point, from the PointFields' names, offsets, types and point_step."""
    names, formats, offsets = [], [], []
    order = ">" if is_bigendian else "<"
    for f in fields:
        if f.datatype not in _POINTFIELD:
            raise TrajkitError(f"PointCloud2 field '{f.name}' has unknown datatype {f.datatype}")
        base = order + _POINTFIELD[f.datatype]
        names.append(f.name)
        formats.append(base if f.count <= 1 else (base, (f.count,)))
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def cloud_to_xyz(msg: Any, topic: str = "PointCloud2") -> np.ndarray:
    """The finite x, y, z points of a PointCloud2 as contiguous (N, 3) float64 (what open3d wants)."""
    names = [f.name for f in msg.fields]
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise TrajkitError(f"{topic}: PointCloud2 lacks field(s) {missing} (fields present: {names})")
    n = int(msg.width) * int(msg.height)
    if n == 0:
        return np.zeros((0, 3))
    dt = cloud_dtype(msg.fields, int(msg.point_step), bool(msg.is_bigendian))
    data = np.asarray(msg.data, dtype=np.uint8)
    row = int(msg.width) * int(msg.point_step)
    if int(msg.row_step) != row and msg.height > 1:  # rows padded: drop the padding of each row
        data = data[: int(msg.row_step) * int(msg.height)].reshape(int(msg.height), int(msg.row_step))[:, :row]
        data = np.ascontiguousarray(data).reshape(-1)
    if data.size < n * int(msg.point_step):
        raise TrajkitError(f"{topic}: PointCloud2 data holds {data.size} bytes, needs {n * int(msg.point_step)}")
    pts = np.frombuffer(data, dtype=dt, count=n)
    xyz = np.empty((n, 3), np.float64)
    xyz[:, 0] = pts["x"]
    xyz[:, 1] = pts["y"]
    xyz[:, 2] = pts["z"]
    return np.ascontiguousarray(xyz[np.isfinite(xyz).all(axis=1)])


def xyz_to_cloud(
    ts: Typestore, hdr: Any, arrays: dict[str, np.ndarray], layout: list[tuple[str, int]], point_step: int,
    height: int = 1,
) -> Any:
    """A PointCloud2 from named column arrays placed at the byte offsets of `layout` [(name, offset)] in a
    `point_step`-byte record (padding allowed, any order)."""
    n = len(next(iter(arrays.values())))
    dt = np.dtype({
        "names": [name for name, _ in layout],
        "formats": [arrays[name].dtype for name, _ in layout],
        "offsets": [off for _, off in layout],
        "itemsize": point_step,
    })
    rec = np.zeros(n, dtype=dt)
    for name, _ in layout:
        rec[name] = arrays[name]
    pf = ts.types["sensor_msgs/msg/PointField"]
    fields = [pf(name=name, offset=off, datatype=_NP_TO_POINTFIELD[arrays[name].dtype.str[1:]], count=1)
              for name, off in layout]
    width = n // height
    return make(
        ts, "sensor_msgs/msg/PointCloud2", header=hdr, height=height, width=width, fields=fields,
        is_bigendian=False, point_step=point_step, row_step=point_step * width,
        data=rec.view(np.uint8).reshape(-1), is_dense=False,
    )


# --- writing ---------------------------------------------------------------------------------------------------


class BagWriter:
    """Write a ROS1 .bag or a ROS2 bag folder atomically: everything goes to a temporary path beside the
    target, renamed onto it only when closed without error. `storage` is the ROS2 storage plugin (STORAGES); a
    ROS1 bag has none and only checks the name (`trajkit simulate herd` refuses --storage with a ROS1 bag)."""

    def __init__(self, path: str | os.PathLike, fmt: str = "ros1", storage: str = "mcap") -> None:
        if storage not in STORAGES:
            raise TrajkitError(f"unknown ROS2 storage '{storage}'; use one of {', '.join(STORAGES)}")
        self.path = Path(path)
        self.fmt = fmt
        self.storage = storage
        self.ts = typestore_for(fmt)
        self._conns: dict[str, Any] = {}
        self._stack = contextlib.ExitStack()
        self._writer: Any = None

    def __enter__(self) -> BagWriter:
        parent = self.path.parent
        parent.mkdir(parents=True, exist_ok=True)
        if self.fmt == "ros1" and self.path.suffix != ".bag":
            raise TrajkitError(f"{self.path}: a ROS1 bag's name must end in .bag")
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_dir(self.path))
        if self.fmt == "ros1":
            from rosbags.rosbag1 import Writer as Writer1

            self._writer = Writer1(tmp)
        else:
            from rosbags.rosbag2 import Writer as Writer2

            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(tmp, version=9, storage_plugin=plugin)
        self._writer.open()
        return self

    def write(self, topic: str, msgtype: str, stamp: int, msg: Any, latching: bool = False) -> None:
        """Serialise and write one message at bag time `stamp` (ns)."""
        conn = self._conns.get(topic)
        if conn is None:
            if self.fmt == "ros1":
                conn = self._writer.add_connection(topic, msgtype, typestore=self.ts, latching=int(latching))
            else:
                conn = self._writer.add_connection(topic, msgtype, typestore=self.ts)
            self._conns[topic] = conn
        if self.fmt == "ros1":
            data = self.ts.serialize_ros1(msg, msgtype)
        else:
            data = self.ts.serialize_cdr(msg, msgtype)
        self._writer.write(conn, int(stamp), data)

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            self._writer.close()
        except BaseException:
            self._stack.__exit__(*sys.exc_info())
            raise
        self._stack.__exit__(exc_type, exc, tb)


# --- reading ---------------------------------------------------------------------------------------------------


class BagReader:
    """Read a ROS1 .bag or ROS2 bag folder (sqlite3 or mcap) with the bag's own stored message definitions
    (falling back to the built-in store plus vision_msgs); every failure is a TrajkitError naming the bag."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise TrajkitError(f"{self.path}: no such bag")
        is2 = self.path.suffix != ".bag"
        self._reader = None
        try:
            self._reader = AnyReader([self.path], default_typestore=typestore_for("ros2" if is2 else "ros1"))
            self._reader.open()
        except Exception as e:  # rosbags raises many types for damaged files; all mean "this bag is bad"
            raise TrajkitError(f"{self.path}: not a readable bag (truncated or corrupt?): {_why(e)}") from None
        self.topics: dict[str, str] = {c.topic: c.msgtype for c in self._reader.connections}
        self.counts: dict[str, int] = {}
        for c in self._reader.connections:
            self.counts[c.topic] = self.counts.get(c.topic, 0) + int(c.msgcount)

    def close(self) -> None:
        """Close the underlying reader."""
        if self._reader is not None:
            with contextlib.suppress(Exception):
                self._reader.close()
            self._reader = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def require(self, topic: str, what: str, msgtypes: tuple[str, ...] = ()) -> None:
        """Raise a TrajkitError listing the topics present when `topic` is absent or of the wrong type."""
        if topic not in self.topics:
            present = ", ".join(f"{t} [{m}]" for t, m in sorted(self.topics.items())) or "none"
            raise TrajkitError(f"{self.path}: no {what} topic '{topic}' (topics present: {present})")
        if msgtypes and self.topics[topic] not in msgtypes:
            raise TrajkitError(
                f"{self.path}: topic '{topic}' has type {self.topics[topic]}, expected {' or '.join(msgtypes)}"
            )

    def messages(self, topics: Iterable[str]) -> Iterator[tuple[str, int, Any]]:
        """Yield (topic, bag time ns, deserialised message) in bag-time order for the given topics."""
        wanted = set(topics)
        conns = [c for c in self._reader.connections if c.topic in wanted]
        it = self._reader.messages(connections=conns)
        while True:
            try:
                conn, t, raw = next(it)
                msg = self._reader.deserialize(raw, conn.msgtype)
            except StopIteration:
                return
            except TrajkitError:
                raise
            except Exception as e:  # damaged chunk / record / CDR payload
                raise TrajkitError(f"{self.path}: not a readable bag (truncated or corrupt?): {_why(e)}") from None
            yield conn.topic, int(t), msg


def _why(e: BaseException) -> str:
    """A short reason from a library exception."""
    text = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__
