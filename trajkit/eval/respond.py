"""`trajkit respond`: how a trained model predicts every agent of one scene to respond to candidate robot futures
(after Fig. 4 of Eiffert & Sukkarieh, "Predicting Responses to a Robot's Future Motion using Generative RNNs").

Flow: the model's horizon -> the windows of the tables for it -> the window of the scene whose last observed step is
nearest the asked time, among those with the controlled agent present (`pick_window`) -> candidate robot paths
(`trajkit.planning.paths`) -> one batched `predict` and one batched `sample` over the window repeated once per
path (`predict_responses`) -> a figure (`trajkit.eval.respond_figure`), a JSON, a long Parquet table and a Markdown
summary, written as one unit (`write_response`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, publish_files
from trajkit.core.ranges import check_range
from trajkit.models import pretrained
from trajkit.models.base import TrajectoryModel, check_rate
from trajkit.planning.paths import FAMILIES, RobotState, named_paths, read_paths_file, robot_state
from trajkit.table.batch import Batch, repeat_batch
from trajkit.table.schema import TrackTable, read_tables
from trajkit.table.windows import WindowSet, WindowSpec, build_windows, data_hash_of

OUTPUT_FILES = ("response.png", "response.svg", "response.parquet", "response.json")
"""What `write_response` publishes, the JSON (the main file) last."""

SCAN_CHUNK = 128
"""Windows gathered at a time while looking for the nearest one with the controlled agent."""

NEED_VELOCITY = tuple(n for n in FAMILIES if n not in ("actual", "stop"))
"""Built-in paths extrapolated from the robot's last observed velocity."""


@dataclass
class Scenario:
    """The chosen window: one-window `batch` (with its ground truth, for drawing only), where and when it is, the
    robot's state, and the prediction targets (`targets`: agent slots of the batch; `agent_ids`: their table ids)."""

    model: TrajectoryModel
    batch: Batch
    dataset: str
    scene: str
    t_last: float
    asked_t: float
    robot: RobotState
    targets: np.ndarray
    agent_ids: list[int]
    robot_id: int | None
    transform: dict[str, Any] | None
    data_hash_matches: bool = True
    robot_top_speed: float | None = None  # m/s: the controlled agent's fastest step in its whole track of the scene

    @property
    def hz(self) -> float:
        """The grid rate (Hz)."""
        return float(self.batch.hz)


@dataclass
class Response:
    """The predictions per path: `paths` {name: [pred_len, 2]}, and for the targets (in `Scenario.targets` order)
    `mean` / `sigma` [P, A, pred_len, 2], `rho` [P, A, pred_len], `samples` [k, P, A, pred_len, 2] (None for k = 0)."""

    scenario: Scenario
    paths: dict[str, np.ndarray]
    mean: np.ndarray
    sigma: np.ndarray
    rho: np.ndarray
    samples: np.ndarray | None
    k: int
    seed: int
    notes: list[str] = field(default_factory=list)
    background: dict[str, Any] = field(default_factory=dict)
    tiny_note: str = ""  # set when the largest response is under TINY_RESPONSE_M (also in notes; the figure's title)

    @property
    def names(self) -> list[str]:
        """Path names, in order."""
        return list(self.paths)

    @property
    def reference(self) -> str:
        """The path the others are compared with: `actual` where it was asked for, else the first."""
        return "actual" if "actual" in self.paths else self.names[0]

    @property
    def same_for_every_path(self) -> bool:
        """Whether every path gave the same predicted means (a model that ignores the plan)."""
        return bool(np.allclose(self.mean, self.mean[:1], atol=1e-6, rtol=0))


def load_model(model_dir: str | Path, precision: str = "float32",
               horizon: tuple[int, int] | None = None) -> TrajectoryModel:
    """The model `model_dir` names (a trained folder, a pretrained name, or a model that needs no weights, built for
    `horizon`: trajkit.models.pretrained), which must record its horizon, set to predict in `precision`."""
    model = pretrained.load(model_dir, horizon)
    model.set_precision(precision)
    hz = getattr(model, "horizon", {}) or {}
    if not {"obs_len", "pred_len"} <= set(hz):
        raise TrajkitError(f"{model_dir}: model records no horizon (obs_len, pred_len): was it trained?")
    return model


def _scene_code(ws: WindowSet, scene: str, source: str) -> int:
    """The scene code of `scene` (or `dataset/scene`) in the window set's rows; an unknown one names what exists."""
    rows = ws.rows
    names = [f"{d}/{s}" for d, s in zip(rows.scene_dataset, rows.scene_names, strict=True)]
    want_ds, _, want = scene.rpartition("/")
    codes = [i for i, (d, s) in enumerate(zip(rows.scene_dataset, rows.scene_names, strict=True))
             if s == want and (not want_ds or d == want_ds)]
    if not codes:
        shown = ", ".join(rows.scene_names[:20]) + (f" ... ({len(names)} in all)" if len(names) > 20 else "")
        raise TrajkitError(f"{source}: no scene {scene!r}; scenes: {shown}")
    if len(codes) > 1:
        raise TrajkitError(f"{source}: scene {scene!r} is in several datasets; name one of "
                           f"{', '.join(names[c] for c in codes)}")
    return codes[0]


def pick_window(ws: WindowSet, scene: str, at: float, need_velocity: bool, need_actual: bool,
                source: str = "data") -> tuple[int, Batch]:
    """The window of `scene` whose last observed step is nearest `at` seconds (t = frame / grid rate) among those
    with the controlled agent at the last observed step (and at the one before where a path needs its velocity,
    and at every future step where `actual` is asked for); returns its index and one-window Batch. An unknown
    scene, a scene without a controlled agent, a time outside the scene or no suitable window is a TrajkitError."""
    rows, spec, hz = ws.rows, ws.spec, ws.hz
    code = _scene_code(ws, scene, source)
    name = rows.scene_names[code]
    lo, hi = (int(v) for v in np.searchsorted(rows.scene, [code, code + 1]))
    if not rows.controlled[lo:hi].any():
        with_robot = sorted({rows.scene_names[s] for s in np.unique(rows.scene[rows.controlled])})
        has = (f"; scenes with one: {', '.join(with_robot)} (`trajkit scenes {source}` lists their spans)"
               if with_robot else "; no scene here has one")
        raise TrajkitError(f"{source}: scene {name!r} has no controlled agent (robot or vehicle whose plan is known), "
                           f"so there is no robot path to vary{has}")
    t0, t1 = rows.frame[lo] / hz, rows.frame[hi - 1] / hz
    if not t0 <= at <= t1:
        raise TrajkitError(f"--at {at:g} s is outside scene {name!r}, which spans {t0:.2f} .. {t1:.2f} s")
    idx = np.flatnonzero(ws.scene == code)
    if not len(idx):
        raise TrajkitError(f"{source}: scene {name!r} has no window of {spec.obs_len}+{spec.pred_len} steps")
    t_last = (ws.start_frame[idx] + spec.obs_len - 1) / hz
    order = idx[np.argsort(np.abs(t_last - at), kind="stable")]
    obs = spec.obs_len
    for c in range(0, len(order), SCAN_CHUNK):
        chunk = order[c : c + SCAN_CHUNK]
        b = ws.batch(chunk)
        ok = b.robot_mask[:, obs - 1].numpy().copy()
        if need_velocity:
            ok &= b.robot_mask[:, obs - 2].numpy()
        if need_actual:
            ok &= b.robot_mask[:, obs:].all(dim=1).numpy()
        if ok.any():
            j = int(np.flatnonzero(ok)[0])
            return int(chunk[j]), ws.batch([int(chunk[j])])
    needs = ["at its last observed step"] + (["at the step before (for its velocity)"] if need_velocity else []) \
        + (["through its whole recorded future (for 'actual')"] if need_actual else [])
    raise TrajkitError(f"{source}: no window of scene {name!r} ({spec.obs_len}+{spec.pred_len} steps) has the "
                       f"controlled agent {', '.join(needs)}")


def _table_of(tables: list[TrackTable], dataset: str, scene: str) -> TrackTable:
    """The table holding `dataset`/`scene`."""
    for t in tables:
        df = t.df
        if ((df["scene"] == scene) & (df["dataset"] == dataset)).any():
            return t
    raise TrajkitError(f"no table holds {dataset}/{scene}")  # cannot happen: the windows came from these tables


def _nearest_id(rows: pd.DataFrame, frame: int, xy: np.ndarray) -> int | None:
    """The agent_id of the row at `frame` nearest `xy` (within 1 cm: the windows hold float32 copies)."""
    at = rows[rows["frame"].to_numpy() == frame]
    if not len(at):
        return None
    d = np.hypot(at["x"].to_numpy() - xy[0], at["y"].to_numpy() - xy[1])
    j = int(np.argmin(d))
    return int(at["agent_id"].iloc[j]) if d[j] < 1e-2 else None


def table_ids(table: TrackTable, batch: Batch, scene: str, dataset: str, slots: np.ndarray
              ) -> tuple[list[int], int | None]:
    """The table's agent_id of each agent slot of the one-window `batch` (the windows hold internal codes), found
    by position at the agent's first present step; and the controlled agent's id (at the last observed step)."""
    obs = batch.obs_len
    start = int(batch.start_frame[0])
    df = table.df
    sub = df[(df["scene"] == scene) & (df["dataset"] == dataset)
             & df["frame"].between(start, start + obs + batch.pred_len - 1)]
    people, ctrl = sub[~sub["controlled"].to_numpy()], sub[sub["controlled"].to_numpy()]
    mask, pos = batch.mask[0].numpy(), batch.pos[0].double().numpy()
    ids = []
    for a in slots:
        s = int(np.flatnonzero(mask[a])[0])
        found = _nearest_id(people, start + s, pos[a, s])
        if found is None:
            found = _nearest_id(ctrl, start + s, pos[a, s])  # another controlled agent, as a neighbour
        ids.append(found if found is not None else -1 - int(a))
    robot = _nearest_id(ctrl, start + obs - 1, batch.robot_pos[0, obs - 1].double().numpy())
    return ids, robot


def load_scenario(model_dir: str | Path, data: str | Path, scene: str, at: float, paths: list[str],
                  precision: str = "float32") -> Scenario:
    """Model, windows of its horizon (all folds: no split is involved), and the window of `scene` nearest `at`."""
    model = load_model(model_dir, precision)
    hz = model.horizon
    data = Path(data)
    tables = read_tables(data)
    files = [data] if data.is_file() else sorted(data.glob("*.parquet"))
    spec = WindowSpec(int(hz["obs_len"]), int(hz["pred_len"]), within_fold=False)
    ws = build_windows(tables, spec, data_hash=data_hash_of(files), source=str(data))
    check_rate(model, ws.hz, str(data))
    need_velocity = any(n in NEED_VELOCITY for n in paths)
    i, batch = pick_window(ws, scene, at, need_velocity, "actual" in paths, str(data))
    dataset, name = batch.dataset[0], batch.scene[0]
    targets = np.flatnonzero(batch.target[0].numpy())
    table = _table_of(tables, dataset, name)
    ids, robot_id = table_ids(table, batch, name, dataset, targets)
    transform = (table.meta.get("transforms") or {}).get(name)
    return Scenario(model=model, batch=batch, dataset=dataset, scene=name,
                    t_last=float((ws.start_frame[i] + spec.obs_len - 1) / ws.hz), asked_t=float(at),
                    robot=robot_state(batch, 0), targets=targets, agent_ids=ids, robot_id=robot_id,
                    transform=transform if isinstance(transform, dict) else None,
                    data_hash_matches=not getattr(model, "data_hash", "") or model.data_hash == ws.data_hash,
                    robot_top_speed=track_top_speed(table.df, dataset, name, ws.hz))


def track_top_speed(df: Any, dataset: str, scene: str, hz: float) -> float | None:
    """The controlled agent's fastest speed (m/s) over consecutive grid frames of its track in `scene` of `dataset`
    (the planner's lattice stays within it; two datasets may share a scene name, as table_ids allows); None without
    a controlled agent, two consecutive frames or any motion (a robot that never moved sets no cap: the lattice
    keeps its reference speeds)."""
    g = df[(df["dataset"] == dataset) & (df["scene"] == scene) & df["controlled"]].sort_values("frame")
    f, xy = g["frame"].to_numpy(), g[["x", "y"]].to_numpy(np.float64)
    step = np.diff(f) == 1
    if not step.any():
        return None
    top = float(np.hypot(*np.diff(xy, axis=0)[step].T).max() * hz)
    return top if top > 0 else None


def build_paths(sc: Scenario, names: list[str], paths_file: str | Path | None, turn_deg: float
                ) -> dict[str, np.ndarray]:
    """The candidate robot paths of the scenario (`planning.paths.named_paths`)."""
    pred_len = sc.batch.pred_len
    from_file = read_paths_file(paths_file, pred_len) if paths_file is not None else None
    return named_paths(names, sc.robot, pred_len, sc.hz, turn_deg, from_file)


def predict_responses(sc: Scenario, paths: dict[str, np.ndarray], k: int = 20, seed: int = 0) -> Response:
    """Every target's predicted response to each path: the window repeated once per path (`repeat_batch`), one
    `predict` call with `robot_future` [P, pred_len, 2] and one seeded `sample` call of k draws (none for k = 0).
    The model sees the observed part of the window only (`Batch.observed`)."""
    names = list(paths)
    rep = repeat_batch(sc.batch.observed(), len(names))
    future = torch.from_numpy(np.stack([paths[n] for n in names]).astype(np.float32))
    with torch.no_grad():
        params = sc.model.predict(rep, robot_future=future).params.detach().cpu().double().numpy()
        draws = (sc.model.sample(rep, k, robot_future=future, seed=seed).detach().cpu().double().numpy()
                 if k > 0 else None)
    t = sc.targets
    notes = []
    if sc.robot.velocity is not None and sc.robot.speed < 0.05 and any(n in NEED_VELOCITY for n in names):
        notes.append(f"the robot moves at {sc.robot.speed:.2f} m/s: the velocity-based paths barely leave its "
                     "position")
    if not sc.data_hash_matches:
        notes.append("these tables are not the ones the model was trained on (data hash differs)")
    params = params[:, t]  # [P, A, pred_len, 5] (one advanced index: numpy keeps the axes in place)
    r = Response(scenario=sc, paths=paths, mean=params[..., :2], sigma=params[..., 2:4], rho=params[..., 4],
                 samples=None if draws is None else draws[:, :, t], k=k, seed=seed, notes=notes)
    r.tiny_note = tiny_response_note(r)
    if r.tiny_note:
        r.notes.append(r.tiny_note)
    return r


TINY_RESPONSE_M = 1e-3
"""Below this largest response (m) the paths' predictions lie on top of each other in the figure: said in words."""


def tiny_response_note(r: Response) -> str:
    """A note when the largest predicted response to any path is under TINY_RESPONSE_M (the model barely uses the
    plan), else ""."""
    if not getattr(r.scenario.model, "reads_robot_plan", False):
        return ""  # said separately: the same prediction for every path
    largest = max((x["max_shift_m"] for x in summary_rows(r) if x["max_shift_m"] == x["max_shift_m"]), default=0.0)
    if largest >= TINY_RESPONSE_M:
        return ""
    return (f"the largest predicted response to any path is {1000 * largest:.3f} mm (under "
            f"{1000 * TINY_RESPONSE_M:g} mm): the paths' predictions lie on top of each other")


def summary_rows(r: Response) -> list[dict[str, Any]]:
    """Per path: the targets' mean and largest displacement at the final step from their prediction under the
    reference path (`actual` where asked), and the smallest predicted distance of any target to the robot."""
    ref = r.names.index(r.reference)
    out = []
    for p, name in enumerate(r.names):
        shift = np.hypot(*(r.mean[p, :, -1] - r.mean[ref, :, -1]).T) if r.mean.shape[1] else np.zeros(0)
        dist = np.hypot(*(r.mean[p] - r.paths[name][None]).transpose(2, 0, 1)) if r.mean.shape[1] else np.zeros(0)
        out.append({"path": name, "mean_shift_m": float(shift.mean()) if shift.size else float("nan"),
                    "max_shift_m": float(shift.max()) if shift.size else float("nan"),
                    "min_distance_to_robot_m": float(dist.min()) if dist.size else float("nan")})
    return out


def summary_markdown(r: Response) -> str:
    """The short Markdown summary `trajkit respond` prints."""
    sc = r.scenario
    b = sc.batch
    head = (f"{sc.model.display_name} on {sc.dataset}/{sc.scene}: window {b.obs_len}+{b.pred_len} steps at "
            f"{sc.hz:g} Hz, last observed step t = {sc.t_last:.2f} s (asked {sc.asked_t:g} s); {len(sc.targets)} "
            f"agents; robot at ({sc.robot.position[0]:.2f}, {sc.robot.position[1]:.2f}) m, {sc.robot.speed:.2f} m/s"
            + ("" if sc.model.precision == "float32" else f"; inference in {sc.model.precision}"))
    rows = [[x["path"], 1000 * x["mean_shift_m"], 1000 * x["max_shift_m"], x["min_distance_to_robot_m"]]
            for x in summary_rows(r)]  # responses in millimetres: a model's are often a fraction of one
    table = markdown.table(["path", f"mean shift vs {r.reference} at final step (mm)", "max shift (mm)",
                            "min distance to robot (m)"], rows, align=["---", "---:", "---:", "---:"])
    lines = [head, "", table]
    if not getattr(sc.model, "reads_robot_plan", False):
        lines.append(f"{sc.model.display_name} ignores the robot's plan: the same prediction for every path\n")
    lines += [f"note: {n}\n" for n in r.notes]
    return "\n".join(lines)


def response_json(r: Response) -> dict[str, Any]:
    """The JSON record: the window, per path the robot path and per agent id the predicted means, sigmas, rho."""
    sc = r.scenario
    b = sc.batch

    def xy(a: np.ndarray) -> list[list[float]]:
        return [[round(float(p), 6) for p in q] for q in a]

    obs = b.obs_len
    robot_obs = b.robot_pos[0, :obs].double().numpy()[b.robot_mask[0, :obs].numpy()]
    return {
        "model": sc.model.name, "display_name": sc.model.display_name, "precision": sc.model.precision,
        "reads_robot_plan": bool(getattr(sc.model, "reads_robot_plan", False)),
        "dataset": sc.dataset, "scene": sc.scene, "asked_t_s": sc.asked_t, "last_observed_t_s": sc.t_last,
        "start_frame": int(b.start_frame[0]), "obs_len": obs, "pred_len": b.pred_len, "hz": sc.hz,
        "k": r.k, "seed": r.seed, "reference_path": r.reference, "same_for_every_path": r.same_for_every_path,
        "robot": {"agent_id": sc.robot_id, "observed": xy(robot_obs), "position": xy(sc.robot.position[None])[0],
                  "velocity": None if sc.robot.velocity is None else xy(sc.robot.velocity[None])[0]},
        "paths": [{"name": n, "robot_path": xy(r.paths[n]),
                   "agents": {str(aid): {"mean": xy(r.mean[p, a]), "sigma": xy(r.sigma[p, a]),
                                         "rho": [round(float(v), 6) for v in r.rho[p, a]]}
                              for a, aid in enumerate(sc.agent_ids)}}
                  for p, n in enumerate(r.names)],
        "summary": summary_rows(r), "notes": r.notes, "background": r.background or None,
    }


def response_frame(r: Response) -> pd.DataFrame:
    """The long table: one row per path, agent and future step (1..pred_len) with t in the table's clock."""
    sc = r.scenario
    p_n, a_n, s_n = r.mean.shape[:3]
    pi, ai, si = (g.reshape(-1) for g in np.meshgrid(np.arange(p_n), np.arange(a_n), np.arange(s_n), indexing="ij"))
    return pd.DataFrame({
        "path": pd.Series(np.asarray(r.names, dtype=object)[pi], dtype="string"),
        "agent_id": np.asarray(sc.agent_ids, np.int64)[ai] if a_n else np.zeros(0, np.int64),
        "step": (si + 1).astype(np.int64),
        "t": sc.t_last + (si + 1) / sc.hz,
        "x": r.mean[..., 0].reshape(-1), "y": r.mean[..., 1].reshape(-1),
        "sigma_x": r.sigma[..., 0].reshape(-1), "sigma_y": r.sigma[..., 1].reshape(-1), "rho": r.rho.reshape(-1),
    })


def write_response(r: Response, fig: Any, out: str | Path) -> Path:
    """Publish response.{png,svg,parquet,json} into `out` as one unit (`core.io.publish_files`)."""

    def build(stage: Path) -> None:
        fig.savefig(stage / "response.png", format="png", dpi=150, bbox_inches="tight")
        fig.savefig(stage / "response.svg", format="svg", bbox_inches="tight")
        response_frame(r).to_parquet(stage / "response.parquet", index=False)
        (stage / "response.json").write_text(json.dumps(response_json(r), indent=1, allow_nan=False) + "\n")

    return publish_files(out, [Path(f) for f in OUTPUT_FILES], build)


def run_respond(model_dir: str | Path, data: str | Path, scene: str, at: float, out: str | Path,
                paths: list[str] | None = None, paths_file: str | Path | None = None, k: int = 20,
                turn_deg: float = 30.0, root: str | Path | None = None, seed: int = 0, precision: str = "float32"
                ) -> str:
    """`trajkit respond`: everything checked before anything is written; returns the Markdown summary."""
    from trajkit.eval.respond_figure import find_background, response_figure

    out = check_writable(out)
    names = list(paths if paths is not None else ["actual", "keep", "left", "right", "stop"])
    check_range("k", k)
    check_range("turn_deg", turn_deg)
    sc = load_scenario(model_dir, data, scene, at, names, precision)
    candidates = build_paths(sc, names, paths_file, turn_deg)
    r = predict_responses(sc, candidates, k=k, seed=seed)
    background = find_background(sc.dataset, sc.scene, sc.transform, root)
    r.background = background.record()
    if background.note:
        r.notes.append(background.note)
    fig = response_figure(r, background)
    write_response(r, fig, out)
    return summary_markdown(r) + f"\nwritten: {out}/{', '.join(OUTPUT_FILES)}"
