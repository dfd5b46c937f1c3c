"""Rigid-body helpers for robot data: quaternions, SE(3) as 4x4 matrices, a small tf tree, pose interpolation.

Kept apart from `trajkit.datasets.geometry` (2D image homographies) on purpose: this is the 3D robot side.
Quaternions are (x, y, z, w) as in ROS; transforms map points of the child frame into the parent frame.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from trajkit.core.errors import TrajkitError


def se3(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """A 4x4 homogeneous transform from a 3x3 rotation and a 3-vector translation."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def from_quat(q_xyzw: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """A 4x4 transform from a ROS quaternion (x, y, z, w) and a translation."""
    return se3(Rotation.from_quat(np.asarray(q_xyzw, np.float64)).as_matrix(), np.asarray(translation, np.float64))


def to_quat(t: np.ndarray) -> np.ndarray:
    """The ROS quaternion (x, y, z, w) of a 4x4 transform's rotation."""
    return Rotation.from_matrix(t[:3, :3]).as_quat()


def inv(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    r = t[:3, :3]
    return se3(r.T, -r.T @ t[:3, 3])


def apply(t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points; returns contiguous float64."""
    return np.ascontiguousarray(pts @ t[:3, :3].T + t[:3, 3], dtype=np.float64)


def yaw_of(t: np.ndarray) -> float:
    """Heading (rad) of a transform's x axis projected on the horizontal plane."""
    return float(np.arctan2(t[1, 0], t[0, 0]))


class TfTree:
    """Static transforms between named frames; `lookup(target, source)` composes along the tree in either direction."""

    def __init__(self) -> None:
        self._edges: dict[str, dict[str, np.ndarray]] = {}

    def add(self, parent: str, child: str, t_parent_child: np.ndarray) -> None:
        """Record that `t_parent_child` maps child-frame points into the parent frame."""
        self._edges.setdefault(parent, {})[child] = t_parent_child
        self._edges.setdefault(child, {})[parent] = inv(t_parent_child)

    @property
    def frames(self) -> list[str]:
        """All frame names known to the tree, sorted."""
        return sorted(self._edges)

    def lookup(self, target: str, source: str) -> np.ndarray:
        """Transform mapping points in `source` into `target`; TrajkitError naming the frames when unconnected."""
        if source == target:
            return np.eye(4)
        prev: dict[str, tuple[str, np.ndarray]] = {}
        queue = deque([source])
        seen = {source}
        while queue:
            f = queue.popleft()
            for g, t_f_g in self._edges.get(f, {}).items():
                if g in seen:
                    continue
                seen.add(g)
                prev[g] = (f, t_f_g)
                if g == target:
                    return self._compose(source, target, prev)
                queue.append(g)
        raise TrajkitError(
            f"no transform between frames '{source}' and '{target}' in /tf_static "
            f"(frames present: {', '.join(self.frames) or 'none'})"
        )

    @staticmethod
    def _compose(source: str, target: str, prev: dict[str, tuple[str, np.ndarray]]) -> np.ndarray:
        """Compose the BFS path into one transform mapping `source` points into `target`."""
        # prev[g] = (f, T_f_g) where T_f_g maps points in g into f. Path source -> ... -> target.
        path = [target]
        while path[-1] != source:
            path.append(prev[path[-1]][0])
        path.reverse()  # source, ..., target
        out = np.eye(4)
        for b in path[1:]:
            t_a_b = prev[b][1]  # maps b-points into a
            out = inv(t_a_b) @ out  # a-points into b, after previous hops
        return out


class PoseTrack:
    """A time series of 6-DoF poses (e.g. odometry) with interpolation: linear position, slerp orientation."""

    def __init__(self, stamps_ns: np.ndarray, xyz: np.ndarray, quat_xyzw: np.ndarray, source: str = "odometry"):
        order_ok = np.all(np.diff(stamps_ns) > 0)
        if not order_ok:
            bad = int(np.argmax(np.diff(stamps_ns) <= 0)) + 1
            raise TrajkitError(
                f"{source}: messages out of order or repeated at message {bad} "
                f"(stamp {stamps_ns[bad] / 1e9:.6f} s after {stamps_ns[bad - 1] / 1e9:.6f} s)"
            )
        if len(stamps_ns) < 2:
            raise TrajkitError(f"{source}: needs at least 2 messages to interpolate poses, got {len(stamps_ns)}")
        self.source = source
        self.t0 = int(stamps_ns[0])
        self.stamps_ns = np.asarray(stamps_ns, np.int64)
        self._ts = (self.stamps_ns - self.t0) / 1e9
        self.xyz = np.asarray(xyz, np.float64)
        self._slerp = Slerp(self._ts, Rotation.from_quat(np.asarray(quat_xyzw, np.float64)))

    def covers(self, stamp_ns: int | np.ndarray) -> np.ndarray:
        """True where a stamp lies inside the pose series' time span."""
        s = np.asarray(stamp_ns, np.int64)
        return (s >= self.stamps_ns[0]) & (s <= self.stamps_ns[-1])

    def check_covers(self, stamps_ns: np.ndarray, what: str) -> None:
        """Raise TrajkitError naming the first stamp of `what` outside the pose series."""
        ok = self.covers(stamps_ns)
        if not ok.all():
            i = int(np.argmin(ok))
            raise TrajkitError(
                f"{self.source} does not cover {what} {i} at stamp {stamps_ns[i] / 1e9:.6f} s "
                f"(odometry spans {self.stamps_ns[0] / 1e9:.6f} .. {self.stamps_ns[-1] / 1e9:.6f} s); "
                f"{int((~ok).sum())} of {len(ok)} stamps uncovered"
            )

    def at(self, stamps_ns: np.ndarray) -> np.ndarray:
        """Interpolated poses (K, 4, 4) at the given stamps (which must be covered)."""
        s = (np.asarray(stamps_ns, np.int64) - self.t0) / 1e9
        out = np.tile(np.eye(4), (len(s), 1, 1))
        out[:, :3, :3] = self._slerp(s).as_matrix()
        for k in range(3):
            out[:, k, 3] = np.interp(s, self._ts, self.xyz[:, k])
        return out
