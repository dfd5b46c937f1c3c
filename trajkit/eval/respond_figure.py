"""The figure of `trajkit respond`, after Fig. 4 of Eiffert & Sukkarieh: one scene, the agents' observed paths and
ground-truth futures, the robot's observed path and its candidate futures (one colour per path), each path's
predicted mean trajectories with 1-sigma ellipses at the final step and faint sampled futures, over the scene's
reference image where there is one.

The background: a dataset's reference frame (SDD `<root>/<scene>/video<n>/reference.jpg`, ETH/UCY
`<root>/{eth,ucy}/<scene>/reference.png`, or `<root>/<scene>/reference.{jpg,png}`) is placed in world metres through
the scene's 3x3 pixel -> world matrix of the table metadata (`transforms`). An axis-aligned matrix (a scale and
offset per axis, possibly a flip, with shear and perspective under half a pixel over the image: SDD's measured
scales, the UCY fits) is drawn exactly with `imshow` and the extent of the mapped image corners, no resampling. Any
other matrix (rotation, shear, perspective) is resampled with `cv2.warpPerspective` onto a north-up metre raster
covering the mapped corners (outside the image transparent), then drawn with that raster's extent. A scene in
world coordinates already (method `world`: ETH's obsmat, DUT, CITR) has no pixel -> world matrix, so no background.

The figure is a `matplotlib.figure.Figure` made without pyplot (no global state, any thread); artists carry gids
(`robot:<path>`, `pred:<path>:<agent>`, `ellipse:<path>:<agent>`, `samples:<path>`, `background`, ...) so tests
and SVG readers can find them.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import patheffects
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Ellipse, Patch

from trajkit.core.errors import TrajkitError
from trajkit.core.settings import data_root

PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
           "tab:cyan")
"""Path colours in order (tab10 without its grey, which the agents' own paths use)."""
AGENT_COLOUR = "0.3"
ROBOT_COLOUR = "black"
MAX_RASTER_PX = 2000
"""Longest side of a warped background raster."""


@dataclass
class Background:
    """A reference image placed in world metres (`image` RGB or RGBA, drawn with `extent` = left, right, bottom,
    top, origin upper), or none (`image` None), with how it was placed and why not."""

    image: np.ndarray | None = None
    extent: tuple[float, float, float, float] | None = None
    how: str = ""
    path: Path | None = None
    note: str = ""

    def record(self) -> dict[str, Any]:
        """JSON-able description."""
        return {"image": None if self.path is None else str(self.path), "placed": self.how or None,
                "extent_m": None if self.extent is None else [round(float(v), 4) for v in self.extent],
                "note": self.note or None}


def reference_image(root: Path, scene: str) -> tuple[Path, bool] | None:
    """The scene's reference image under a dataset root and whether the scene's pixels are UCY's (origin at the
    frame centre, y up), or None. Looked for: `<root>/<scene>/reference.{jpg,png}`, SDD's
    `<root>/<location>/video<n>/reference.jpg` for a scene `<location>_<n>`, ETH/UCY's
    `<root>/{eth,ucy}/<scene>/reference.png`."""
    cands: list[tuple[Path, bool]] = [(root / scene / f"reference.{ext}", False) for ext in ("jpg", "png")]
    m = re.fullmatch(r"(.+)_(\d+)", scene)
    if m:
        cands.append((root / m.group(1) / f"video{m.group(2)}" / "reference.jpg", False))
    cands += [(root / "eth" / scene / "reference.png", False), (root / "ucy" / scene / "reference.png", True)]
    return next((c for c in cands if c[0].is_file()), None)


def image_pixels(width: int, height: int, centred_y_up: bool) -> np.ndarray:
    """3x3 map from image indices (column, row) to the pixels a scene's matrix reads: the same for SDD, UCY's
    centred, y-up pixels for UCY splines."""
    if not centred_y_up:
        return np.eye(3)
    return np.array([[1.0, 0.0, -width / 2], [0.0, -1.0, height / 2], [0.0, 0.0, 1.0]])


def _map(h: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Apply a homography to pixel arrays: [n, 2] world points."""
    p = h @ np.stack([u, v, np.ones_like(u)])
    return (p[:2] / p[2]).T


def place_image(img: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float, float], str]:
    """The image (RGB, rows top to bottom) in world metres through `h` (image indices -> metres): exactly with an
    extent where `h` is axis-aligned, else warped (see the module docstring). Returns image, extent, method."""
    rows, cols = img.shape[:2]
    # shear under half a pixel over the whole image, and no perspective to speak of
    aligned = (min(abs(h[0, 0]), abs(h[1, 1])) > 0
               and abs(h[0, 1]) * rows + abs(h[1, 0]) * cols < 0.5 * min(abs(h[0, 0]), abs(h[1, 1]))
               and abs(h[2, 0]) * cols + abs(h[2, 1]) * rows < 1e-6 * abs(h[2, 2]))
    if aligned:
        (x0, y0), (x1, y1) = _map(h, np.array([-0.5, cols - 0.5]), np.array([-0.5, rows - 0.5]))
        out = img
        if x0 > x1:
            out, (x0, x1) = out[:, ::-1], (x1, x0)
        if y0 < y1:  # the first row maps lowest: flip so that row 0 is the top
            out, (y0, y1) = out[::-1], (y1, y0)
        return np.ascontiguousarray(out), (float(x0), float(x1), float(y1), float(y0)), "extent"
    import cv2

    corners = _map(h, np.array([-0.5, cols - 0.5, cols - 0.5, -0.5]), np.array([-0.5, -0.5, rows - 0.5, rows - 0.5]))
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    res = max(hi[0] - lo[0], hi[1] - lo[1]) / min(MAX_RASTER_PX, max(rows, cols))  # metres per raster pixel
    w_out, h_out = int(math.ceil((hi[0] - lo[0]) / res)), int(math.ceil((hi[1] - lo[1]) / res))
    to_raster = np.array([[1 / res, 0, -lo[0] / res - 0.5], [0, -1 / res, hi[1] / res - 0.5], [0, 0, 1]])
    rgba = np.dstack([img[..., :3], np.full(img.shape[:2], 255, np.uint8)])
    warped = cv2.warpPerspective(rgba, to_raster @ h, (w_out, h_out), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0, 0))
    return warped, (float(lo[0]), float(lo[0] + w_out * res), float(hi[1] - h_out * res), float(hi[1])), "warp"


def find_background(dataset: str, scene: str, transform: dict[str, Any] | None,
                    root: str | Path | None = None) -> Background:
    """The scene's reference image placed in metres, or an empty Background saying why not. `root` is the
    dataset's raw folder (default: `$TRAJKIT_DATA/<dataset>`, `core.settings.data_root`)."""
    if root is None:
        base = data_root()
        if base is None:
            return Background(note="")  # no raw data configured: nothing to look for, nothing to say
        root = base / dataset
    root = Path(root)
    found = reference_image(root, scene)
    if found is None:
        return Background()
    path, centred = found
    matrix = None if transform is None else transform.get("matrix")
    if transform is None or transform.get("method") == "world" or matrix is None:
        return Background(path=path, note=f"no background: the table records no pixel -> world matrix for {scene} "
                                           f"(its positions were in metres already), so {path} cannot be placed")
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise TrajkitError(f"{path}: not a readable image")
    img = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    try:
        m = np.asarray(matrix, np.float64).reshape(3, 3)
    except ValueError:
        raise TrajkitError(f"table metadata: transforms.{scene}.matrix is not a 3x3 matrix") from None
    placed, extent, how = place_image(img, m @ image_pixels(img.shape[1], img.shape[0], centred))
    return Background(image=placed, extent=extent, how=how, path=path)


def path_colours(names: list[str]) -> dict[str, str]:
    """One colour per path, in order."""
    return {n: PALETTE[i % len(PALETTE)] for i, n in enumerate(names)}


def sigma_ellipse(mu: np.ndarray, sx: float, sy: float, rho: float, colour: str, gid: str) -> Ellipse:
    """The 1-sigma ellipse of a bivariate Gaussian (semi-axes the square roots of the covariance's eigenvalues)."""
    cov = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    vals, vecs = np.linalg.eigh(cov)
    vals = np.maximum(vals, 0.0)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    e = Ellipse(tuple(mu), 2 * math.sqrt(vals[1]), 2 * math.sqrt(vals[0]), angle=angle, facecolor=to_rgba(colour, 0.12),
                edgecolor=colour, lw=1.0, zorder=5)
    e.set_gid(gid)
    return e


def response_figure(r: Any, background: Background | None = None) -> Figure:
    """The Fig. 4-style figure of `r`, a `trajkit.eval.respond.Response` (not imported here: respond imports this
    module), over `background` where given; equal aspect, metres on both axes."""
    sc = r.scenario
    b = sc.batch
    obs = b.obs_len
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    ax = fig.add_subplot()
    colours = path_colours(r.names)
    pts: list[np.ndarray] = []

    halo: list[Any] = []  # over an image, a white outline keeps the paths visible on any ground
    if background is not None and background.image is not None:
        im = ax.imshow(background.image, extent=background.extent, origin="upper", zorder=0, interpolation="bilinear")
        im.set_gid("background")
        halo = [patheffects.withStroke(linewidth=4.5, foreground="white", alpha=0.8)]

    pos, mask = b.pos[0].double().numpy(), b.mask[0].numpy()
    targets = set(int(a) for a in sc.targets)
    for a in range(pos.shape[0]):  # neighbours that are not predicted: context only
        if a not in targets and mask[a, :obs].any():
            p = pos[a, :obs][mask[a, :obs]]
            ax.plot(p[:, 0], p[:, 1], color="0.6", lw=0.9, zorder=2, gid=f"neighbour:{a}")
    last = {}
    for slot, aid in zip(sc.targets, sc.agent_ids, strict=True):
        p = pos[slot, :obs][mask[slot, :obs]]
        ax.plot(p[:, 0], p[:, 1], color=AGENT_COLOUR, lw=1.4, zorder=3, gid=f"observed:{aid}", path_effects=halo)
        ax.plot(p[-1:, 0], p[-1:, 1], "o", color=AGENT_COLOUR, ms=3.5, zorder=6, gid=f"now:{aid}")
        last[aid] = p[-1]
        fut = mask[slot, obs:]
        if fut.any():
            f = np.vstack([p[-1:], pos[slot, obs:][fut]])
            ax.plot(f[:, 0], f[:, 1], color=AGENT_COLOUR, lw=1.1, ls=(0, (2, 2)), zorder=3, gid=f"truth:{aid}")
            pts.append(f)
        pts.append(p)

    rm = b.robot_mask[0, :obs].numpy()
    rp = b.robot_pos[0, :obs].double().numpy()[rm]
    ax.plot(rp[:, 0], rp[:, 1], color=ROBOT_COLOUR, lw=2.6, zorder=7, gid="robot:observed", path_effects=halo)
    now = sc.robot.position
    ax.plot([now[0]], [now[1]], "s", color=ROBOT_COLOUR, ms=6, zorder=8, gid="robot:now")
    pts.append(rp)

    path_handles = []
    for p_i, name in enumerate(r.names):
        c = colours[name]
        path = np.vstack([now[None], r.paths[name]])
        (h,) = ax.plot(path[:, 0], path[:, 1], color=c, lw=2.6, alpha=0.95, zorder=7, gid=f"robot:{name}",
                       label=f"robot path: {name}", path_effects=halo)
        ax.plot(path[-1:, 0], path[-1:, 1], "o", color=c, ms=5, zorder=8, gid=f"robot-end:{name}")
        path_handles.append(h)
        pts.append(path)
        if r.samples is not None:
            segs = [np.vstack([last[aid][None], r.samples[s, p_i, a]])
                    for s in range(r.samples.shape[0]) for a, aid in enumerate(sc.agent_ids)]
            if segs:
                lc = LineCollection(segs, colors=[to_rgba(c, 0.14)], linewidths=0.6, zorder=1.5)
                lc.set_gid(f"samples:{name}")
                ax.add_collection(lc, autolim=False)
        for a, aid in enumerate(sc.agent_ids):
            m = np.vstack([last[aid][None], r.mean[p_i, a]])
            ax.plot(m[:, 0], m[:, 1], color=c, lw=1.3, zorder=4, gid=f"pred:{name}:{aid}")
            sx, sy = r.sigma[p_i, a, -1]
            ax.add_patch(sigma_ellipse(r.mean[p_i, a, -1], float(sx), float(sy), float(r.rho[p_i, a, -1]), c,
                                       f"ellipse:{name}:{aid}"))
            pts += [m, r.mean[p_i, a, -1] + np.array([[sx, sy], [-sx, -sy]])]

    handles = [Line2D([], [], color=AGENT_COLOUR, lw=1.4, label="agents: observed"),
               Line2D([], [], color=AGENT_COLOUR, lw=1.1, ls=(0, (2, 2)), label="agents: ground-truth future"),
               Line2D([], [], color=ROBOT_COLOUR, lw=2.6, marker="s", ms=5, label="robot: observed"),
               *path_handles,
               Line2D([], [], color="0.45", lw=1.3, label="predicted mean (colour of its path)"),
               Patch(facecolor=to_rgba("0.45", 0.12), edgecolor="0.45", label="1-sigma at the final step")]
    if r.samples is not None:
        handles.append(Line2D([], [], color=to_rgba("0.45", 0.4), lw=0.6, label=f"{r.k} samples per path"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)

    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = max(1.0, 0.08 * float((hi - lo).max()))
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    span = hi - lo + 2 * pad  # size the figure to the scene's aspect: a 7-inch-wide plot beside the legend
    fig.set_size_inches(10.0, float(np.clip(7.0 * span[1] / span[0], 3.5, 9.0)) + 1.0)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.2 if background is None or background.image is None else 0.0)
    title = (f"{sc.model.display_name}: responses to {len(r.names)} robot path{'s' if len(r.names) != 1 else ''}, "
             f"{sc.dataset}/{sc.scene}, t = {sc.t_last:.2f} s ({b.obs_len}+{b.pred_len} steps at {sc.hz:g} Hz)")
    if not getattr(sc.model, "reads_robot_plan", False):
        title += f"\n{sc.model.display_name} ignores the robot's plan: the same prediction for every path"
    if r.tiny_note:
        title += f"\n{r.tiny_note}"
    ax.set_title(title, fontsize=10)
    return fig
