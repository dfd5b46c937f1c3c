"""Cutting the windows of one scene: candidate starts, the filters (an empty frame inside, a fold boundary, the
stride, no prediction target) and their counts, vectorised over the scene's frames and agents.

Shared by the in-memory window set (`trajkit.table.windows.build_windows`, all rows at once) and the lazy one
(`trajkit.table.lazy`, one scene read at a time): both cut a scene's windows with these functions, so they agree.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.table.batch import TARGET_MIN_OBS_FRACTION, target_rule


@dataclass(frozen=True)
class WindowSpec:
    """Which windows to cut: lengths in grid steps, the stride between window starts (in frames), and whether a
    window must lie inside one fold (the paper's 5-fold protocol; False for leave-one-scene-out protocols, where
    whole scenes are held out), and the target rule: the paper's (`batch.target_rule`), or with `full_presence`
    the ETH/UCY benchmark's (present at every step of the window, so ADE and FDE score the same people)."""

    obs_len: int
    pred_len: int
    stride: int = 1
    within_fold: bool = True
    full_presence: bool = False

    @property
    def total(self) -> int:
        """Steps per window, obs_len + pred_len."""
        return self.obs_len + self.pred_len

    def check(self) -> None:
        """Refuse lengths that cannot give windows."""
        if self.obs_len < 2:
            raise TrajkitError(f"obs_len must be at least 2 steps, got {self.obs_len}")
        if self.pred_len < 1:
            raise TrajkitError(f"pred_len must be at least 1 step, got {self.pred_len}")
        if self.stride < 1:
            raise TrajkitError(f"stride must be at least 1 frame, got {self.stride}")


class SceneRows(Protocol):
    """The flat row arrays windows are cut from (`trajkit.table.windows.WindowRows`), sorted by scene, frame, agent."""

    frame: np.ndarray
    fold: np.ndarray
    controlled: np.ndarray
    agent: np.ndarray
    scene_names: list[str]


def scene_windows(rows: SceneRows, lo: int, hi: int, spec: WindowSpec) -> dict[str, Any]:
    """Windows of the scene whose rows are rows[lo:hi] (sorted by frame): starts, row ranges, filter counts."""
    frame = rows.frame[lo:hi]
    fold = rows.fold[lo:hi]
    uframes, first_row = np.unique(frame, return_index=True)
    ufold = fold[first_row]
    n_f = len(uframes)
    t_len = spec.total
    report = {"candidate_starts": 0, "spanning_empty_frame": 0, "spanning_fold_boundary": 0, "off_stride": 0,
              "no_target": 0}
    empty = {"start": np.zeros(0, np.int64), "r0": np.zeros(0, np.int64), "r1": np.zeros(0, np.int64),
             "fold": np.zeros(0, np.int8), "n_agents": np.zeros(0, np.int32), "report": report}
    span = int(uframes[-1] - uframes[0] + 1) if n_f else 0
    report["candidate_starts"] = max(span - t_len + 1, 0)
    if n_f < t_len:
        return empty
    i = np.arange(n_f - t_len + 1)
    contiguous = (uframes[i + t_len - 1] - uframes[i]) == t_len - 1
    same_fold = ufold[i] == ufold[i + t_len - 1] if spec.within_fold else np.ones(len(i), bool)
    on_stride = (uframes[i] - uframes[0]) % spec.stride == 0
    report["spanning_empty_frame"] = report["candidate_starts"] - int(contiguous.sum())
    report["spanning_fold_boundary"] = int((contiguous & ~same_fold).sum())
    report["off_stride"] = int((contiguous & same_fold & ~on_stride).sum())
    ok = contiguous & same_fold & on_stride
    starts_i = i[ok]
    if len(starts_i) == 0:
        return empty
    # rows of each window: [first row of frame start, first row of frame start + T) in the scene's rows
    bounds = np.append(first_row, hi - lo)
    r0 = bounds[starts_i] + lo
    r1 = bounds[starts_i + t_len] + lo

    # targets: dense presence of non-controlled agents over the scene's frames, cumulative over time
    nc = ~rows.controlled[lo:hi]
    f_idx = np.searchsorted(uframes, frame[nc])
    a_codes, a_idx = np.unique(rows.agent[lo:hi][nc], return_inverse=True)
    present = np.zeros((n_f + 1, len(a_codes)), np.int32)
    present[f_idx + 1, a_idx] = 1
    cum = np.cumsum(present, axis=0)
    obs = spec.obs_len
    n_targets = np.zeros(len(starts_i), np.int32)
    n_agents = np.zeros(len(starts_i), np.int32)
    for c in range(0, len(starts_i), 1024):  # chunks bound the [windows, agents] temporaries
        s = starts_i[c : c + 1024]
        n_obs = cum[s + obs] - cum[s]
        last = present[s + obs]  # presence at the last observed step (row s + obs - 1, shifted by one)
        is_t = target_rule(n_obs, last > 0, obs)
        if spec.full_presence:
            is_t &= (cum[s + t_len] - cum[s]) == t_len
        n_targets[c : c + 1024] = is_t.sum(axis=1)
        n_agents[c : c + 1024] = (n_obs > 0).sum(axis=1)
    has_t = n_targets > 0
    report["no_target"] = int((~has_t).sum())
    return {"start": uframes[starts_i][has_t], "r0": r0[has_t], "r1": r1[has_t], "fold": ufold[starts_i][has_t],
            "n_agents": n_agents[has_t], "report": report}


def scene_part(rows: SceneRows, lo: int, hi: int, code: int, spec: WindowSpec) -> dict[str, Any]:
    """The windows of scene `code`, whose rows are rows[lo:hi], with its name and span in frames (for errors)."""
    part = scene_windows(rows, lo, hi, spec)
    part["scene"] = np.full(len(part["start"]), code, np.int32)
    part["span"] = (int(rows.frame[hi - 1] - rows.frame[lo] + 1) if hi > lo else 0, rows.scene_names[code])
    return part


def collect_parts(parts: Sequence[dict[str, Any]], spec: WindowSpec, hz: float, source: str
                  ) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """The scenes' windows as typed flat arrays and the summed filter report; refuse a horizon longer than every
    scene, or no window at all, saying which filter removed them."""
    longest = max((p["span"] for p in parts), default=(0, ""))
    if longest[0] < spec.total:
        raise TrajkitError(
            f"{source}: horizon of {spec.obs_len}+{spec.pred_len} = {spec.total} steps "
            f"({spec.total / hz:.2f} s at {hz:g} Hz) "
            f"is longer than any scene (longest: {longest[1] or '-'}, {longest[0]} frames)"
        )
    report = {k: int(sum(p["report"][k] for p in parts)) for k in parts[0]["report"]}
    types = {"start": np.int64, "r0": np.int64, "r1": np.int64, "fold": np.int8, "n_agents": np.int32,
             "scene": np.int32}
    cat = {k: np.concatenate([p[k] for p in parts]).astype(t) for k, t in types.items()}
    report["windows"] = len(cat["start"])
    if len(cat["start"]) == 0:
        raise TrajkitError(f"{source}: no windows of {spec.obs_len}+{spec.pred_len} steps: {describe_filters(report)}")
    return cat, report


def describe_filters(report: dict[str, int]) -> str:
    """One line saying how many candidate windows each filter removed."""
    return (
        f"{report.get('candidate_starts', 0)} candidate starts; removed: "
        f"{report.get('spanning_empty_frame', 0)} span a frame with no rows (gap, or a frame dropped by type "
        f"exclusion), {report.get('spanning_fold_boundary', 0)} cross a fold boundary, "
        f"{report.get('off_stride', 0)} off the stride, {report.get('no_target', 0)} have no prediction target "
        f"(an agent present at the last observed step and in >= {TARGET_MIN_OBS_FRACTION:.0%} of observed steps)"
    )
