"""Per-scan LiDAR perception: crop, ground extraction, clustering, cluster centres, camera projection and
association of 2D detections to clusters.

Points arrive in a gravity-aligned local frame (world axes, origin at the robot's base), so the ground is close
to z = 0 and "height above ground" means something. Ground extraction (default `grid`): per 1 m cell the lowest
point; a quadratic surface fitted robustly to those minima (cells far above it hold only obstacles); each cell's
ground is its own minimum where that lies near the surface, else the surface. This copes with a slope plus bumps
where one plane does not (`plane`, open3d RANSAC, is kept for comparison). Clustering (default `grid`): 2D
connected components of the obstacle cells (cv2), which for ~0.2 m cells is Euclidean clustering at ~0.3-0.5 m;
`dbscan` runs open3d DBSCAN on a voxel-downsampled cloud instead.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.optimize import linear_sum_assignment

from trajkit.core.config import STRICT
from trajkit.core.errors import TrajkitError


@dataclass
class PerceptionSettings:
    """Perception parameters (the `[perception]` table of pipelines/arath.toml)."""

    __pydantic_config__ = STRICT

    crop_radius_m: float = 20.0
    output_radius_m: float = 15.0
    body_min: tuple[float, float, float] = (-0.95, -0.55, -0.5)
    body_max: tuple[float, float, float] = (0.65, 0.55, 1.2)
    ground_method: str = "grid"
    ground_cell_m: float = 1.0
    ground_tol_m: float = 0.2
    ground_smooth_cells: float = 1.5
    obstacle_min_m: float = 0.3
    obstacle_max_m: float = 2.5
    cluster_method: str = "grid"
    cluster_cell_m: float = 0.2
    voxel_m: float = 0.15
    dbscan_eps_m: float = 0.45
    cluster_min_points: int = 6
    cluster_min_extent_m: float = 0.2
    cluster_max_extent_m: float = 4.0
    cluster_min_top_m: float = 0.6
    object_axes_m: tuple[float, float] = (1.15, 0.40)
    object_centre_height_m: float = 0.95
    object_half_height_m: float = 0.38
    centre_offset_gain: float = 0.785
    shape_class: str = "cow"
    shape_top_m: tuple[float, float] = (1.0, 1.9)
    shape_extent_m: tuple[float, float] = (0.5, 3.0)
    shape_vote_weight: float = 0.1
    no_detection_vote_weight: float = 0.5
    assoc_min_score: float = 0.3
    detection_tolerance_s: float = 0.06

    def check(self) -> None:
        """Refuse unknown methods or impossible values."""
        if self.ground_method not in ("grid", "plane"):
            raise TrajkitError(f"perception.ground_method must be 'grid' or 'plane', got '{self.ground_method}'")
        if self.cluster_method not in ("grid", "dbscan"):
            raise TrajkitError(f"perception.cluster_method must be 'grid' or 'dbscan', got '{self.cluster_method}'")
        if self.crop_radius_m <= 0 or self.ground_cell_m <= 0 or self.cluster_cell_m <= 0:
            raise TrajkitError("perception: crop radius and cell sizes must be > 0")


def crop(points_base: np.ndarray, s: PerceptionSettings) -> np.ndarray:
    """Mask of points within the crop radius (horizontal, base frame) and outside the robot's body box."""
    r2 = points_base[:, 0] ** 2 + points_base[:, 1] ** 2
    lo, hi = np.asarray(s.body_min), np.asarray(s.body_max)
    body = ((points_base >= lo) & (points_base <= hi)).all(axis=1)
    return (r2 <= s.crop_radius_m**2) & ~body


def ground_height_grid(local: np.ndarray, s: PerceptionSettings) -> np.ndarray:
    """Ground height under each point (local frame, robot base at the origin on the ground)."""
    cell = s.ground_cell_m
    n = int(np.ceil(s.crop_radius_m / cell)) + 1
    size = 2 * n
    ix = np.clip((local[:, 0] // cell).astype(np.int64) + n, 0, size - 1)
    iy = np.clip((local[:, 1] // cell).astype(np.int64) + n, 0, size - 1)
    flat = ix * size + iy
    zmin = np.full(size * size, np.inf)
    np.minimum.at(zmin, flat, local[:, 2])
    occ = np.flatnonzero(np.isfinite(zmin))
    cx = (occ // size - n + 0.5) * cell
    cy = (occ % size - n + 0.5) * cell
    # the base stands on the ground: one certain ground sample at the origin, weighted like a few cells
    ax = np.concatenate([cx, np.zeros(4)])
    ay = np.concatenate([cy, np.zeros(4)])
    az = np.concatenate([zmin[occ], np.zeros(4)])
    a = np.column_stack([np.ones_like(ax), ax, ay, ax * ax, ax * ay, ay * ay])
    keep = np.ones(len(az), bool)
    coef = np.zeros(6)
    for _ in range(3):
        if keep.sum() < 6:
            break
        coef, *_ = np.linalg.lstsq(a[keep], az[keep], rcond=None)
        keep = (az - a @ coef) < s.ground_tol_m
        keep[-4:] = True
    surf = a[: len(occ)] @ coef
    own = zmin[occ]
    # second scale: the quadratic misses bumps, so add a smoothed field of the ground cells' residuals
    # (normalised convolution), then re-decide which cells are ground evidence against that surface
    for _ in range(2):
        ev = own - surf < s.ground_tol_m
        res = np.zeros(size * size)
        wt = np.zeros(size * size)
        res[occ[ev]] = (own - surf)[ev]
        wt[occ[ev]] = 1.0
        num = gaussian_filter(res.reshape(size, size), s.ground_smooth_cells, mode="nearest").reshape(-1)
        den = gaussian_filter(wt.reshape(size, size), s.ground_smooth_cells, mode="nearest").reshape(-1)
        surf = surf + np.where(den[occ] > 0.05, num[occ] / np.maximum(den[occ], 1e-9), 0.0)
    ground = np.where(own - surf < s.ground_tol_m, own, surf)
    g = np.zeros(size * size)
    g[occ] = ground
    return g[flat]


def ground_height_plane(local: np.ndarray, s: PerceptionSettings) -> np.ndarray:
    """Ground height under each point from one RANSAC plane (open3d); a baseline for uneven ground."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(local, np.float64)))
    (a, b, c, d), _ = pc.segment_plane(distance_threshold=0.1, ransac_n=3, num_iterations=60)
    if abs(c) < 1e-3:
        return np.zeros(len(local))
    return -(a * local[:, 0] + b * local[:, 1] + d) / c


def obstacles(local: np.ndarray, s: PerceptionSettings) -> tuple[np.ndarray, np.ndarray]:
    """Mask of non-ground points in the obstacle height band, and every point's height above ground."""
    if len(local) == 0:
        return np.zeros(0, bool), np.zeros(0)
    g = ground_height_grid(local, s) if s.ground_method == "grid" else ground_height_plane(local, s)
    h = local[:, 2] - g
    return (h > s.obstacle_min_m) & (h < s.obstacle_max_m), h


def cluster(pts: np.ndarray, s: PerceptionSettings) -> tuple[np.ndarray, np.ndarray]:
    """Cluster labels (-1 = noise) and the indices into `pts` (obstacle points, local frame) they refer to:
    every point for `grid`; one point per `voxel_m` voxel for `dbscan` (open3d DBSCAN precomputes all
    neighbourhoods, so it runs on the voxel grid's representatives)."""
    if len(pts) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if s.cluster_method == "dbscan":
        import open3d as o3d

        vox = np.floor(pts / s.voxel_m).astype(np.int64)
        _, sel = np.unique(vox, axis=0, return_index=True)
        sel = np.sort(sel)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts[sel], np.float64)))
        labels = np.asarray(pc.cluster_dbscan(eps=s.dbscan_eps_m, min_points=3, print_progress=False), np.int64)
        return labels, sel
    cell = s.cluster_cell_m
    n = int(np.ceil(s.crop_radius_m / cell)) + 1
    ix = np.clip((pts[:, 0] // cell).astype(np.int64) + n, 0, 2 * n - 1)
    iy = np.clip((pts[:, 1] // cell).astype(np.int64) + n, 0, 2 * n - 1)
    img = np.zeros((2 * n, 2 * n), np.uint8)
    img[ix, iy] = 1
    _, lab = cv2.connectedComponents(img, connectivity=8, ltype=cv2.CV_32S)
    return lab[ix, iy].astype(np.int64) - 1, np.arange(len(pts))


@dataclass
class Clusters:
    """Cluster summaries in the local frame: centres (K, 2), extents, heights, the member points and labels."""

    centre: np.ndarray
    box_min: np.ndarray
    box_max: np.ndarray
    count: np.ndarray
    top: np.ndarray
    extent: np.ndarray
    points: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.centre)


def summarise(labels: np.ndarray, pts: np.ndarray, h: np.ndarray | None, sensor_xy: np.ndarray,
              s: PerceptionSettings) -> Clusters:
    """Size-filter the clusters and estimate each object's centre from its visible surface.

    The points a LiDAR sees lie on the object's near side, so their mean sits in front of the centre. For an
    elliptical body (semi-axes a, b = `object_axes_m`) seen along direction u, the visible arc's mean lies
    gain * r(u) in front of the centre (gain = pi/4 for points uniform in lateral width), where r(u) is the
    centre-to-surface distance along u; the body's angle to u follows from the observed lateral half-width W:
    sin^2(phi) = (W^2 - b^2) / (a^2 - b^2). Beams crossing the body above or below its middle height see a
    cross-section scaled by sqrt(1 - (dz / half height)^2), which scales W and the offset. The centre estimate is
    the middle of the silhouette pushed back along u by that offset.
    """
    ok = labels >= 0
    lab, p = labels[ok], pts[ok]
    empty = Clusters(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0),
                     np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64))
    if len(lab) == 0:
        return empty
    k = int(lab.max()) + 1
    cnt = np.bincount(lab, minlength=k)
    mean = np.column_stack([np.bincount(lab, p[:, i], minlength=k) for i in range(2)]) / np.maximum(cnt, 1)[:, None]
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, lab, p)
    np.maximum.at(hi, lab, p)
    top = hi[:, 2]
    if h is not None:
        ht = np.full(k, -np.inf)
        np.maximum.at(ht, lab, h[ok])
        top = ht
    ext = np.maximum(hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1])
    keep = (cnt >= s.cluster_min_points) & (ext >= s.cluster_min_extent_m) & (ext <= s.cluster_max_extent_m)
    keep &= top >= s.cluster_min_top_m
    # lateral half-width per cluster, perpendicular to the view ray through the mean
    u = mean - sensor_xy
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-6)
    perp = np.column_stack([-u[:, 1], u[:, 0]])
    w = ((p[:, :2] - mean[lab]) * perp[lab]).sum(1)
    wlo = np.full(k, np.inf)
    whi = np.full(k, -np.inf)
    np.minimum.at(wlo, lab, w)
    np.maximum.at(whi, lab, w)
    half = np.clip((whi - wlo) / 2, 0, None)
    # a beam crossing the body above or below its middle sees a smaller cross-section (scale sc); with point
    # heights above ground known, correct the width (by the largest scale) and the offset (by the mean scale)
    sc_mean = np.ones(k)
    sc_max = np.ones(k)
    if h is not None:
        dz = (h[ok] - s.object_centre_height_m) / s.object_half_height_m
        sc = np.sqrt(np.clip(1.0 - dz**2, 0.09, 1.0))
        sc_mean = np.bincount(lab, sc, minlength=k) / np.maximum(cnt, 1)
        sc_max = np.full(k, 0.3)
        np.maximum.at(sc_max, lab, sc)
    a, b = s.object_axes_m
    sin2 = np.clip(((half / sc_max) ** 2 - b**2) / (a**2 - b**2), 0.0, 1.0)
    r = a * b / np.sqrt(b**2 * (1 - sin2) + a**2 * sin2) * sc_mean
    mid = mean + perp * ((whi + wlo) / 2)[:, None]  # lateral: middle of the silhouette, not the point mean
    centre = mid + u * (s.centre_offset_gain * r)[:, None]
    idx = np.flatnonzero(keep)
    remap = np.full(k, -1, np.int64)
    remap[idx] = np.arange(len(idx))
    new = np.full(len(labels), -1, np.int64)
    new[ok] = remap[lab]
    return Clusters(centre[idx], lo[idx], hi[idx], cnt[idx], top[idx], ext[idx], pts, new)


def shape_classes(cl: Clusters, s: PerceptionSettings) -> list[str | None]:
    """A weak LiDAR-only class per cluster: `shape_class` when its top height above ground and horizontal
    extent fall in the configured ranges, else None. It lets tracks the camera never saw be classified."""
    ok = ((cl.top >= s.shape_top_m[0]) & (cl.top <= s.shape_top_m[1]) & (cl.extent >= s.shape_extent_m[0])
          & (cl.extent <= s.shape_extent_m[1]))
    return [s.shape_class if o else None for o in ok]


def project_boxes(clusters: Clusters, t_optical_local: np.ndarray, k: np.ndarray, d: np.ndarray,
                  width: int, height: int, ground_z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Image boxes (K, 4: u0, v0, u1, v1) of each cluster's 3D box (local frame) and a mask of those in view."""
    n = len(clusters)
    if n == 0:
        return np.zeros((0, 4)), np.zeros(0, bool)
    lo, hi = clusters.box_min.copy(), clusters.box_max.copy()
    if ground_z is not None:
        lo[:, 2] = ground_z
    corners = np.stack([np.column_stack([np.where(m & 1, hi[:, 0], lo[:, 0]), np.where(m & 2, hi[:, 1], lo[:, 1]),
                                         np.where(m & 4, hi[:, 2], lo[:, 2])]) for m in range(8)], axis=1)
    flat = corners.reshape(-1, 3)
    cam = flat @ t_optical_local[:3, :3].T + t_optical_local[:3, 3]
    front = (cam[:, 2] > 0.3).reshape(n, 8).all(axis=1)
    rvec, _ = cv2.Rodrigues(t_optical_local[:3, :3])
    uv, _ = cv2.projectPoints(flat, rvec, t_optical_local[:3, 3].astype(np.float64), k, d)
    uv = uv.reshape(n, 8, 2)
    boxes = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    inside = front & (boxes[:, 2] > 0) & (boxes[:, 0] < width) & (boxes[:, 3] > 0) & (boxes[:, 1] < height)
    boxes = np.column_stack([np.clip(boxes[:, 0], 0, width), np.clip(boxes[:, 1], 0, height),
                             np.clip(boxes[:, 2], 0, width), np.clip(boxes[:, 3], 0, height)])
    return boxes, inside


def association_scores(cluster_boxes: np.ndarray, det_boxes: np.ndarray) -> np.ndarray:
    """Score (K, M) of cluster box vs detection box: IoU of the column intervals when the row intervals
    overlap, else 0. A sparse LiDAR covers only a few rows of an animal, so full 2D IoU would undercount."""
    if len(cluster_boxes) == 0 or len(det_boxes) == 0:
        return np.zeros((len(cluster_boxes), len(det_boxes)))
    c, dd = cluster_boxes[:, None, :], det_boxes[None, :, :]
    inter = np.clip(np.minimum(c[..., 2], dd[..., 2]) - np.maximum(c[..., 0], dd[..., 0]), 0, None)
    union = np.maximum(c[..., 2], dd[..., 2]) - np.minimum(c[..., 0], dd[..., 0])
    rows = (np.minimum(c[..., 3], dd[..., 3]) > np.maximum(c[..., 1], dd[..., 1]))
    return np.where(rows, inter / np.maximum(union, 1e-9), 0.0)


def associate(cluster_boxes: np.ndarray, in_view: np.ndarray, det_boxes: np.ndarray, min_score: float) -> np.ndarray:
    """For each cluster, the index of its detection (one-to-one, Hungarian on the score) or -1."""
    out = np.full(len(cluster_boxes), -1, np.int64)
    if len(cluster_boxes) == 0 or len(det_boxes) == 0:
        return out
    sc = association_scores(cluster_boxes, det_boxes)
    sc[~in_view] = 0.0
    rows, cols = linear_sum_assignment(-sc)
    good = sc[rows, cols] >= min_score
    out[rows[good]] = cols[good]
    return out
