"""Models by name (issue 24 item 3): one resolver for every `--model-dir` and `trajkit.load`.

A model is given as a string, read in this order:
- an existing folder, or a path (it holds '/'): the `trajkit train` folder there;
- `name@tag` (e.g. `rrnn_vel@citr_h12`): the pretrained weights shipped under that name in `zoo/pretrained/NAME/`
  (installed as `trajkit.zoo`; the environment variable TRAJKIT_PRETRAINED names another root), each a `trajkit
  train` folder with a card (`card.json`, `card.md`: trajkit.app.pretrained_pack writes them);
- a registered model that predicts without training (its class sets `unfitted`: `ctrv`): built from its zoo config
  without a fit, for the horizon asked for (default 20+12, the paper's 12-step pair); what it lacks is said where it
  is scored.
Anything else is one error that lists the known names.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajkit.core import resources
from trajkit.core.errors import TrajkitError
from trajkit.core.io import read_json_object
from trajkit.models import registry
from trajkit.models.base import MODEL_FILE, TrajectoryModel, read_model_meta
from trajkit.table.windows import spec_for_horizon

ENV = "TRAJKIT_PRETRAINED"
"""Environment variable: a folder of pretrained models to use instead of the packaged zoo/pretrained/."""
CARD_JSON = "card.json"
CARD_MD = "card.md"
SIZE_LIMIT_BYTES = 30_000_000
"""At most 30 MB (10^6 bytes) of pretrained models in all, every file of their folders counted (issue 24)."""
DEFAULT_HORIZON = (spec_for_horizon(12).obs_len, 12)
"""The horizon (observed, predicted steps) of a model built by name when none is asked for: the paper's 20+12."""
NONE_SHIPPED = "no pretrained weights shipped yet"


def root() -> Path:
    """The folder of pretrained models: $TRAJKIT_PRETRAINED, else the packaged zoo/pretrained/ (it may not exist)."""
    env = os.environ.get(ENV)
    return Path(env) if env else resources.folder("zoo") / "pretrained"


def shipped(where: str | Path | None = None) -> dict[str, Path]:
    """Name -> folder of every pretrained model under `where` (default `root()`), sorted by name: the subfolders
    holding a model.json and a card.json (temporary folders, named with a leading dot, are not)."""
    base = Path(where) if where is not None else root()
    if not base.is_dir():
        return {}
    return {p.name: p for p in sorted(base.iterdir())
            if p.is_dir() and not p.name.startswith(".") and (p / MODEL_FILE).is_file() and (p / CARD_JSON).is_file()}


def read_card(folder: str | Path) -> dict[str, Any]:
    """The card.json of a pretrained folder; an error naming it when missing or malformed."""
    return read_json_object(Path(folder) / CARD_JSON, "not a pretrained model folder")


def folder_bytes(folder: str | Path) -> int:
    """Bytes of every file under `folder`."""
    return sum(f.stat().st_size for f in Path(folder).rglob("*") if f.is_file())


def by_name() -> list[str]:
    """Registered models that load by name without weights (their class sets `unfitted`)."""
    return [n for n in registry.names() if registry.get(n).unfitted]


def known_names() -> str:
    """The known names for an error line: the shipped pretrained ones and those that load without weights."""
    have = list(shipped())
    return (f"pretrained: {', '.join(have) if have else '- (' + NONE_SHIPPED + ')'}; "
            f"without weights: {', '.join(by_name())}")


@dataclass(frozen=True)
class Resolved:
    """What a model string names: kind "folder" or "pretrained" (with its folder) or "by_name" (a registered name)."""

    spec: str
    kind: str
    folder: Path | None = None
    name: str = ""


def resolve(spec: str | Path) -> Resolved:
    """Read a model string (the module's docs); an unknown name is one error listing the known ones."""
    s = str(spec)
    if isinstance(spec, Path) or Path(s).is_dir() or "/" in s or os.sep in s:
        return Resolved(s, "folder", Path(s))
    if "@" in s:
        found = shipped()
        if s not in found:
            raise TrajkitError(f"no pretrained model {s!r} (under {root()}); known: {known_names()}")
        return Resolved(s, "pretrained", found[s])
    if s in by_name():
        return Resolved(s, "by_name", name=s)
    why = ("needs trained weights: give a `trajkit train` folder or a pretrained name" if s in registry.names()
           else "is not a model folder or a model name")
    raise TrajkitError(f"{s!r} {why}; known: {known_names()}")


def load(spec: str | Path, horizon: tuple[int, int] | None = None) -> TrajectoryModel:
    """The model a string names (`resolve`). `horizon` (observed, predicted steps) sets that of a model built by
    name (default DEFAULT_HORIZON); a trained one keeps its own, and asking it for another is an error."""
    r = resolve(spec)
    if r.kind == "by_name":
        cls = registry.get(r.name)
        model = cls(registry.load_config(r.name)["model"])
        obs, pred = horizon or DEFAULT_HORIZON
        model.horizon = {"obs_len": int(obs), "pred_len": int(pred)}  # no rate: a closed form runs at any
        return model
    assert r.folder is not None
    model = registry.load(r.folder)
    hz = getattr(model, "horizon", {}) or {}
    if horizon is not None and (hz.get("obs_len"), hz.get("pred_len")) != tuple(horizon):
        raise TrajkitError(f"{r.spec}: trained for {hz.get('obs_len')}+{hz.get('pred_len')} steps, not "
                           f"{horizon[0]}+{horizon[1]} (--obs / --pred set the horizon of a model loaded by name "
                           "without weights)")
    return model


def model_class(spec: str) -> type[TrajectoryModel]:
    """The model class a registered or pretrained name stands for (a pretrained one: the model its folder holds)."""
    if "@" in spec:
        r = resolve(spec)
        assert r.folder is not None
        return registry.get(read_model_meta(r.folder)["name"])
    return registry.get(spec)


def display_name(spec: str) -> str:
    """The table name of a registered or pretrained name: 'RRNN-Vel' or 'RRNN-Vel (pretrained citr_h12)'."""
    shown = model_class(spec).display_name
    return f"{shown} (pretrained {spec.split('@', 1)[1]})" if "@" in spec else shown


def listing_lines(where: str | Path | None = None) -> list[str]:
    """`trajkit models --pretrained`: one tab-separated line per shipped model (name, dataset, horizon, test FDE of
    the paper protocol and of the mean-feedback roll-out, converged, size), or the one line that none is shipped."""
    found = shipped(where)
    if not found:
        return [f"{NONE_SHIPPED} (looked in {Path(where) if where is not None else root()})"]
    lines = ["name\tdataset\thorizon\ttest FDE (m)\tFDE mean fb (m)\tconverged\tsize"]
    for name, d in found.items():
        c = read_card(d)
        t, hz = c.get("test", {}), c.get("horizon", {})

        def m(key: str, t: dict[str, Any] = t) -> str:
            return "-" if t.get(key) is None else f"{float(t[key]):.3f}"

        conv = {True: "yes", False: "no"}.get(c.get("converged"), "-")
        lines.append(f"{name}\t{c.get('dataset', '-')}\t{hz.get('obs_len')}+{hz.get('pred_len')}\t{m('fde')}\t"
                     f"{m('fde_mean_fb')}\t{conv}\t{folder_bytes(d) / 1e6:.2f} MB")
    return lines
