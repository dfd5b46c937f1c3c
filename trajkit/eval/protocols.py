"""Evaluation protocols: which windows train, validate and test a model.

- `folds` (the paper's): every table's test fold is the test set; validation is a held-out time block at the end of
  each scene's other folds (`trajkit.table.windows.split_windows`).
- `paper`: the folds protocol with the paper's settings: every model trains with its zoo config's [train] as is (the
  paper rows: 100 epochs, Adam 0.003, clipping 10, no early stopping), and is scored on k >= 1 sampled roll-outs
  (docs/metrics.md); overrides of the training budget are recorded as departures in the bench report.
- `leave-one-out` (the standard ETH/UCY benchmark, after Social GAN, Gupta et al. 2018): the scenes are grouped
  (ETH, HOTEL, UNIV, ZARA1, ZARA2); for each group present, a model is trained on the scenes of every other group
  and the train-only scenes, validated on a held-out time block at the end of each of those scenes, and tested on all
  windows of the group's scenes. Standardisation statistics are refitted on the training scenes alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.table.windows import Splits, WindowSet, split_windows

PROTOCOLS = ("folds", "leave-one-out", "paper")
"""`paper` is `folds` with the paper's training and evaluation settings enforced (trajkit.eval.benchmark)."""

ETH_UCY_GROUPS: dict[str, tuple[str, ...]] = {
    "ETH": ("seq_eth", "eth"),
    "HOTEL": ("seq_hotel", "hotel"),
    "UNIV": ("students01", "students03", "students001", "students003"),
    "ZARA1": ("zara01",),
    "ZARA2": ("zara02",),
}
"""The benchmark's test groups by scene name (folder names of the ETH/UCY reader). Other scenes (zara03,
uni_examples, ...) are train-only, as in the Social GAN splits."""

PUBLISHED_ETH_UCY: dict[str, dict[str, tuple[float, float]]] = {
    "Linear": {"ETH": (1.33, 2.94), "HOTEL": (0.39, 0.72), "UNIV": (0.82, 1.59), "ZARA1": (0.62, 1.21),
               "ZARA2": (0.77, 1.48)},
    "LSTM": {"ETH": (1.09, 2.41), "HOTEL": (0.86, 1.91), "UNIV": (0.61, 1.31), "ZARA1": (0.41, 0.88),
             "ZARA2": (0.52, 1.11)},
    "S-LSTM": {"ETH": (1.09, 2.35), "HOTEL": (0.79, 1.76), "UNIV": (0.67, 1.40), "ZARA1": (0.47, 1.00),
               "ZARA2": (0.56, 1.17)},
}
"""Social GAN (Gupta et al., CVPR 2018), Table 1: ADE / FDE in metres, 8 observed -> 12 predicted steps at 2.5 Hz,
leave-one-out. UNIV there is students001 + students003."""


@dataclass
class Fold:
    """One train/validation/test split of a protocol; `name` is the held-out group ('' for the folds protocol)."""

    name: str
    scenes: list[str]
    splits: Splits


def group_of(scene: str) -> str | None:
    """The benchmark group of a scene, or None for a train-only scene."""
    for g, names in ETH_UCY_GROUPS.items():
        if scene in names:
            return g
    return None


def refit_stats(ws: WindowSet, scenes: np.ndarray) -> WindowSet:
    """`ws` with its standardisation statistics refitted on the rows of the scene codes `scenes` (metres)."""
    rows = ws.rows
    xy = rows.xy[np.isin(rows.scene, scenes)].astype(np.float64)
    std = xy.std(axis=0)
    return replace(ws, mean=xy.mean(axis=0), std=np.where(std > 1e-12, std, 1.0))


def leave_one_out(ws: WindowSet) -> list[Fold]:
    """One Fold per benchmark group present in `ws`: test on its scenes, train and validate on the others."""
    names = np.asarray(ws.rows.scene_names, dtype=object)
    present = sorted(set(ws.scene.tolist()))
    groups: dict[str, list[int]] = {}
    for sc in present:
        g = group_of(str(names[sc]))
        if g is not None:
            groups.setdefault(g, []).append(sc)
    if not groups:
        raise TrajkitError(f"leave-one-out: no scene of the benchmark groups ({', '.join(ETH_UCY_GROUPS)}) in the "
                           f"data (scenes: {', '.join(map(str, names[present]))})")
    order = [g for g in ETH_UCY_GROUPS if g in groups]
    if len(present) < 2:
        raise TrajkitError("leave-one-out needs at least two scenes")
    out = []
    for g in order:
        held = np.asarray(groups[g])
        is_held = np.isin(ws.scene, held)
        rest = ws.subset(np.flatnonzero(~is_held))
        if len(rest) == 0:
            raise TrajkitError(f"leave-one-out: holding out {g} leaves no training windows")
        s = split_windows(rest, test_fold=False)
        if len(s.train) == 0:
            raise TrajkitError(f"leave-one-out: holding out {g} leaves no training windows after the validation "
                               "split (the other scenes are too short for this horizon)")
        train_scenes = np.unique(rest.scene)
        test = refit_stats(ws.subset(np.flatnonzero(is_held)), train_scenes)
        splits = Splits(train=refit_stats(s.train, train_scenes), val=refit_stats(s.val, train_scenes), test=test,
                        gap=s.gap)
        out.append(Fold(name=g, scenes=[str(names[i]) for i in held], splits=splits))
    return out


def folds(ws: WindowSet) -> list[Fold]:
    """The paper's protocol as a single Fold: each table's test fold is the test set."""
    return [Fold(name="", scenes=sorted({str(ws.rows.scene_names[i]) for i in np.unique(ws.scene)}),
                 splits=split_windows(ws))]


def make_folds(ws: WindowSet, protocol: str) -> list[Fold]:
    """The Folds of `protocol` (one of PROTOCOLS) over the windows `ws`."""
    if protocol in ("folds", "paper"):
        return folds(ws)
    if protocol == "leave-one-out":
        return leave_one_out(ws)
    raise TrajkitError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")
