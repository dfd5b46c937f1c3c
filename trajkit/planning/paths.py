"""Named candidate robot futures (`trajkit respond`, `eval-response`): the recorded one, built-in families
extrapolated from the robot's last observed velocity, and paths read from a CSV file; the robot's state they start
from (`robot_state`) and the keep-course reference the planner's disturbance is measured against (`keep_course`).

A path is `pred_len` planned positions [pred_len, 2] in world metres (the table's frame, x right, y up), one per grid
step after the last observed step, which is what `TrajectoryModel.predict(batch, robot_future=...)` reads.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.models.arcs import ctrv_arc
from trajkit.table.batch import Batch

FAMILIES = ("actual", "keep", "left", "right", "stop", "faster", "slower")
"""Built-in path names: the recorded future, constant velocity, a constant-rate turn left or right, stopping at the
last observed position, and constant velocity at 1.5 or 0.5 times the speed."""

SPEED_FACTORS = {"keep": 1.0, "faster": 1.5, "slower": 0.5}
"""Speed multipliers of the straight families."""

CSV_COLUMNS = ("path", "step", "x", "y")
"""Columns of a `--paths-file`: one row per path and step (1..pred_len), positions in world metres."""


@dataclass(frozen=True)
class RobotState:
    """The controlled agent at the last observed step: position (m) and velocity (m/s) from its last two observed
    positions, and its recorded future [pred_len, 2] (None where it is not recorded at every future step)."""

    position: np.ndarray
    velocity: np.ndarray | None
    recorded: np.ndarray | None

    @property
    def speed(self) -> float:
        """Speed at the last observed step (m/s); 0 when the velocity is unknown."""
        return float(np.hypot(*self.velocity)) if self.velocity is not None else 0.0


def family_path(name: str, state: RobotState, pred_len: int, hz: float, turn_deg: float) -> np.ndarray:
    """The built-in path `name` (FAMILIES) as [pred_len, 2] metres.

    `left` / `right` keep the speed and turn the heading by `turn_deg` degrees over the whole horizon at a
    constant rate (counter-clockwise is left in the x-right, y-up world frame), integrated in closed form so the
    path is an exact arc whatever the step. `stop` holds the last observed position (an immediate stop)."""
    if name == "actual":
        if state.recorded is None:
            raise TrajkitError("path 'actual': the controlled agent's future is not recorded at every step of this "
                               "window")
        return state.recorded.astype(np.float64)
    steps = np.arange(1, pred_len + 1, dtype=np.float64) / hz  # seconds after the last observed step
    p0 = state.position.astype(np.float64)
    if name == "stop":
        return np.repeat(p0[None], pred_len, axis=0)
    if state.velocity is None:
        raise TrajkitError(f"path {name!r}: the controlled agent's velocity is unknown (it is not present at the last "
                           "two observed steps)")
    v = state.velocity.astype(np.float64)
    if name in SPEED_FACTORS:
        return p0 + SPEED_FACTORS[name] * v * steps[:, None]
    if name in ("left", "right"):
        speed = float(np.hypot(*v))
        omega = math.radians(turn_deg) / (pred_len / hz) * (1.0 if name == "left" else -1.0)
        if speed < 1e-9 or abs(omega) < 1e-12:
            return p0 + v * steps[:, None]
        return ctrv_arc(p0, math.atan2(v[1], v[0]), omega, speed, steps)
    raise TrajkitError(f"unknown path {name!r}; built-in: {', '.join(FAMILIES)}")


def robot_state(batch: Batch, i: int) -> RobotState:
    """The controlled agent of window `i` at its last observed step: position, velocity (last two observed
    positions; None where either is absent), recorded future (None where not recorded at every future step)."""
    obs = batch.obs_len
    rp = batch.robot_pos[i].double().numpy()
    rm = batch.robot_mask[i].numpy()
    vel = (rp[obs - 1] - rp[obs - 2]) * batch.hz if rm[obs - 2] and rm[obs - 1] else None
    rec = rp[obs:].copy() if rm[obs:].all() else None
    return RobotState(position=rp[obs - 1].copy(), velocity=vel, recorded=rec)


def keep_course(robot: RobotState, pred_len: int, hz: float) -> np.ndarray:
    """The disturbance reference [pred_len, 2]: the last observed velocity held (respond's `keep`), or holding the
    position where the velocity is unknown (respond's `stop`)."""
    return family_path("keep" if robot.velocity is not None else "stop", robot, pred_len, hz, 0.0)


def read_paths_file(path: str | Path, pred_len: int) -> dict[str, np.ndarray]:
    """Paths `{name: [pred_len, 2]}` from a CSV with columns path,step,x,y (any order of rows; every step 1..pred_len
    of a path exactly once), in the order the names first appear. A bad file is a TrajkitError naming the file and
    the line."""
    p = Path(path)
    if not p.is_file():
        raise TrajkitError(f"{p}: no such paths file")
    steps: dict[str, dict[int, tuple[float, float]]] = {}
    first_line: dict[str, int] = {}
    try:
        with p.open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or [h.strip() for h in header] != list(CSV_COLUMNS):
                raise TrajkitError(f"{p}:1: header must be {','.join(CSV_COLUMNS)}, got {','.join(header or [])!r}")
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(CSV_COLUMNS):
                    raise TrajkitError(f"{p}:{line}: expected {len(CSV_COLUMNS)} fields (path,step,x,y), got "
                                       f"{len(row)}")
                name = row[0].strip()
                if not name:
                    raise TrajkitError(f"{p}:{line}: empty path name")
                try:
                    step = int(row[1])
                    x, y = float(row[2]), float(row[3])
                except ValueError:
                    raise TrajkitError(f"{p}:{line}: step must be an integer and x, y numbers (metres), got "
                                       f"{','.join(row)!r}") from None
                if not (math.isfinite(x) and math.isfinite(y)):
                    raise TrajkitError(f"{p}:{line}: x, y must be finite, got {row[2].strip()}, {row[3].strip()}")
                if not 1 <= step <= pred_len:
                    raise TrajkitError(f"{p}:{line}: step {step} is outside 1..{pred_len} (the model's horizon)")
                got = steps.setdefault(name, {})
                first_line.setdefault(name, line)
                if step in got:
                    raise TrajkitError(f"{p}:{line}: path {name!r} gives step {step} twice")
                got[step] = (x, y)
    except UnicodeDecodeError as e:
        raise TrajkitError(f"{p}: not a text CSV file ({e.reason})") from None
    except csv.Error as e:
        raise TrajkitError(f"{p}: not a valid CSV file ({e})") from None
    if not steps:
        raise TrajkitError(f"{p}: no paths (expected rows path,step,x,y)")
    out = {}
    for name, got in steps.items():
        missing = [s for s in range(1, pred_len + 1) if s not in got]
        if missing:
            shown = ", ".join(map(str, missing[:5])) + (" ..." if len(missing) > 5 else "")
            raise TrajkitError(f"{p}:{first_line[name]}: path {name!r} lacks step(s) {shown} of 1..{pred_len}")
        out[name] = np.asarray([got[s] for s in range(1, pred_len + 1)], np.float64)
    return out


def named_paths(names: list[str], state: RobotState, pred_len: int, hz: float, turn_deg: float,
                    from_file: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The paths to compare, in order: each of `names` (a built-in family or a path of the file), then the file's
    paths not named. A name given twice, a file path named like a built-in, or an unknown name is an error."""
    from_file = from_file or {}
    clash = [n for n in from_file if n in FAMILIES]
    if clash:
        raise TrajkitError(f"paths file: path name(s) {', '.join(clash)} clash with built-in paths; rename them")
    seen = [n for i, n in enumerate(names) if n in names[:i]]
    if seen:
        raise TrajkitError(f"--paths names {', '.join(dict.fromkeys(seen))} more than once")
    unknown = [n for n in names if n not in FAMILIES and n not in from_file]
    if unknown:
        extra = f"; from the paths file: {', '.join(from_file)}" if from_file else ""
        raise TrajkitError(f"unknown path(s) {', '.join(unknown)}; built-in: {', '.join(FAMILIES)}{extra}")
    order = list(names) + [n for n in from_file if n not in names]
    if not order:
        raise TrajkitError("no robot paths to compare: give --paths and/or --paths-file")
    return {n: (from_file[n] if n in from_file else family_path(n, state, pred_len, hz, turn_deg)) for n in order}
