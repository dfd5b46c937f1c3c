"""Tracks vs the simulator's ground truth: CLEAR-MOT (MOTA), IDF1 and ID switches (motmetrics), HOTA (trackeval),
position RMSE of matched pairs and class accuracy.

Evaluated at every scan stamp on the scan-rate tracks written by `trajkit fuse-lidar` (`<out>/scan_rate/`):
ground-truth cows within `radius_m` of the true robot position against tracks of the evaluated class within the
same radius, matched by centre distance (at most `match_m`). HOTA's similarity is max(0, 1 - d / match_m).
Class accuracy: every confirmed track (any class) is matched to every true object (cows and static objects) the
same way; a pair is correct when the track's voted class maps to the object's type (cow vs anything else).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.ranges import check_range
from trajkit.robot.bags import BagReader, scene_name, stamp_ns
from trajkit.robot.fusion import SCAN_RATE_DIR, FuseSpec, load_spec


@dataclass
class Truth:
    """Ground truth per scan stamp: object ids, classes and positions; robot positions."""

    stamps: np.ndarray
    ids: list[np.ndarray]
    classes: list[np.ndarray]
    xy: list[np.ndarray]
    returns: list[np.ndarray]
    robot_stamps: np.ndarray
    robot_xy: np.ndarray


def read_truth(bag: str | os.PathLike, spec: FuseSpec) -> Truth:
    """Read `/truth/objects` and `/truth/robot` from a simulated bag."""
    tp = spec.topics
    with BagReader(bag) as r:
        r.require(tp.truth_objects, "ground-truth objects", ("vision_msgs/msg/Detection3DArray",))
        r.require(tp.truth_robot, "ground-truth robot", ("nav_msgs/msg/Odometry",))
        st, ids, cls, xy, ret, rst, rxy = [], [], [], [], [], [], []
        for topic, _, msg in r.messages([tp.truth_objects, tp.truth_robot]):
            if topic == tp.truth_robot:
                rst.append(stamp_ns(msg.header))
                rxy.append((msg.pose.pose.position.x, msg.pose.pose.position.y))
                continue
            st.append(stamp_ns(msg.header))
            ids.append(np.array([d.id for d in msg.detections], dtype=object))
            cls.append(np.array([d.results[0].hypothesis.class_id if d.results else "" for d in msg.detections],
                                dtype=object))
            xy.append(np.array([(d.bbox.center.position.x, d.bbox.center.position.y) for d in msg.detections]
                               ).reshape(-1, 2))
            ret.append(np.array([_returns(d) for d in msg.detections], dtype=np.float64))
    if not st or not rst:
        raise TrajkitError(f"{bag}: ground-truth topics are empty")
    return Truth(np.array(st, np.int64), ids, cls, xy, ret, np.array(rst, np.int64), np.array(rxy))


def _returns(det: Any) -> float:
    """The simulator's count of LiDAR returns on an object (results[1] 'lidar_returns'); inf when absent."""
    for r in det.results[1:]:
        if r.hypothesis.class_id == "lidar_returns":
            return float(r.hypothesis.score)
    return float("inf")


def read_scan_tracks(tracks_dir: str | os.PathLike, scene: str) -> pd.DataFrame:
    """The scan-rate tracks `fuse-lidar` wrote for `scene`."""
    d = Path(tracks_dir)
    p = d / SCAN_RATE_DIR / f"{scene}.parquet"
    if not p.is_file():
        have = sorted(x.name for x in (d / SCAN_RATE_DIR).glob("*.parquet")) if (d / SCAN_RATE_DIR).is_dir() else []
        raise TrajkitError(f"{p}: no scan-rate tracks for scene '{scene}' (run `trajkit fuse-lidar` first; "
                           f"present: {', '.join(have) or 'none'})")
    return pd.read_parquet(p)


def _pairs(a: np.ndarray, b: np.ndarray, max_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    rows, cols = linear_sum_assignment(np.where(d <= max_d, d, 1e6))
    ok = d[rows, cols] <= max_d
    return rows[ok], cols[ok], d[rows, cols][ok]


def evaluate(bag: str | os.PathLike, tracks_dir: str | os.PathLike, spec: FuseSpec | None = None,
             cls: str = "cow", radius_m: float | None = None, match_m: float = 1.0, min_returns: int = 10
             ) -> dict[str, Any]:
    """All metrics for one bag and its fused tracks, as a dict of plain numbers.

    True objects with fewer than `min_returns` LiDAR returns in a scan (occluded) are "don't care" there:
    a track on one is neither a hit nor a false positive (0 makes every object within the radius count)."""
    try:
        import motmetrics as mm
        from trackeval.metrics import HOTA
    except ImportError as e:
        raise TrajkitError(f"eval-tracks needs motmetrics and trackeval ({e}); install trajkit's dev extras") from None

    check_range("match_m", match_m)
    check_range("min_returns", min_returns)
    spec = spec or load_spec()
    radius = radius_m if radius_m is not None else spec.perception.output_radius_m
    bag = Path(bag)
    scene = scene_name(bag)
    truth = read_truth(bag, spec)
    st = read_scan_tracks(tracks_dir, scene)
    cow_labels = {k for k, v in spec.class_map.items() if v == cls}
    by_stamp = {int(k): g for k, g in st.groupby("stamp_ns")}
    robot_x = np.interp(truth.stamps, truth.robot_stamps, truth.robot_xy[:, 0])
    robot_y = np.interp(truth.stamps, truth.robot_stamps, truth.robot_xy[:, 1])
    acc = mm.MOTAccumulator(auto_id=True)
    gt_map: dict[str, int] = {}
    tr_map: dict[int, int] = {}
    hota_gt, hota_tr, hota_sim = [], [], []
    n_class, n_class_ok, n_dontcare = 0, 0, 0
    for k, stamp in enumerate(truth.stamps):
        rob = np.array([robot_x[k], robot_y[k]])
        gxy, gid, gcls = truth.xy[k], truth.ids[k], truth.classes[k]
        inside = np.linalg.norm(gxy - rob, axis=1) <= radius
        visible = truth.returns[k] >= min_returns
        near = inside & visible
        g = by_stamp.get(int(stamp))
        txy = g[["x", "y"]].to_numpy() if g is not None else np.zeros((0, 2))
        tid = g["track_id"].to_numpy() if g is not None else np.zeros(0, np.int64)
        tlab = g["label"].to_numpy() if g is not None else np.zeros(0, object)
        tnear = np.linalg.norm(txy - rob, axis=1) <= radius
        # class accuracy over all objects and all tracks
        ri, ci, _ = _pairs(gxy[near], txy[tnear], match_m)
        if len(ri):
            gc = gcls[near][ri] == cls
            tc = np.isin(tlab[tnear][ci], list(cow_labels))
            n_class += len(ri)
            n_class_ok += int((gc == tc).sum())
        gsel = near & (gcls == cls)
        tsel = tnear & np.isin(tlab, list(cow_labels))
        care = inside & (gcls == cls)
        if (care & ~visible).any() and tsel.any():  # drop tracks that sit on occluded (don't-care) cows
            ti_all = np.flatnonzero(tsel)
            gi_all = np.flatnonzero(care)
            ri, ci, _ = _pairs(gxy[gi_all], txy[ti_all], match_m)
            on_dc = ~visible[gi_all[ri]]
            tsel[ti_all[ci[on_dc]]] = False
            n_dontcare += int(on_dc.sum())
        g_xy, g_ids = gxy[gsel], gid[gsel]
        t_xy, t_ids = txy[tsel], tid[tsel]
        d2 = mm.distances.norm2squared_matrix(g_xy, t_xy, max_d2=match_m**2)
        gi = np.array([gt_map.setdefault(x, len(gt_map)) for x in g_ids], dtype=int)
        ti = np.array([tr_map.setdefault(int(x), len(tr_map)) for x in t_ids], dtype=int)
        acc.update(gi.tolist(), ti.tolist(), d2)
        d = np.linalg.norm(g_xy[:, None] - t_xy[None], axis=2) if len(gi) and len(ti) else np.zeros((len(gi), len(ti)))
        hota_gt.append(gi)
        hota_tr.append(ti)
        hota_sim.append(np.clip(1.0 - d / match_m, 0.0, 1.0).reshape(len(gi), len(ti)))
    mh = mm.metrics.create()
    summ = mh.compute(acc, metrics=["mota", "idf1", "num_switches", "num_false_positives", "num_misses",
                                    "num_objects", "recall", "precision"], name="all")
    ev = acc.mot_events
    matched = ev[ev["Type"].isin(["MATCH", "SWITCH"])]
    sq = matched["D"].to_numpy(np.float64)
    data = {
        "num_timesteps": len(hota_gt), "num_gt_ids": len(gt_map), "num_tracker_ids": len(tr_map),
        "num_gt_dets": int(sum(len(x) for x in hota_gt)), "num_tracker_dets": int(sum(len(x) for x in hota_tr)),
        "gt_ids": hota_gt, "tracker_ids": hota_tr, "similarity_scores": hota_sim,
    }
    hota = HOTA().eval_sequence(data)
    row = summ.loc["all"]
    return {
        "MOTA": float(row["mota"]),
        "IDF1": float(row["idf1"]),
        "HOTA": float(np.mean(hota["HOTA"])),
        "ID switches": int(row["num_switches"]),
        "RMSE m": float(np.sqrt(sq.mean())) if len(sq) else float("nan"),
        "class accuracy": n_class_ok / n_class if n_class else float("nan"),
        "recall": float(row["recall"]),
        "precision": float(row["precision"]),
        "false positives": int(row["num_false_positives"]),
        "misses": int(row["num_misses"]),
        "ground-truth objects": int(row["num_objects"]),
        "tracks on occluded cows (ignored)": n_dontcare,
        "min returns": min_returns,
        "scans": len(truth.stamps),
    }


def format_lines(m: dict[str, Any]) -> str:
    """`MOTA 0.912` style lines, one metric per line."""
    out = []
    for k, v in m.items():
        out.append(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}")
    return "\n".join(out)


def format_markdown(m: dict[str, Any], title: str) -> str:
    """The metrics as a Markdown table."""
    return f"### {title}\n\n" + markdown.table(["metric", "value"], m.items())
