"""The bench report, `table1.json`: one pydantic model, `BenchReport`, that `trajkit bench` writes through and
`trajkit table1` (the merge) and `trajkit curves` read through, so a report is checked once, by its type.

Versions. `schema_version` counts changes to the report's keys or their meaning; `SCHEMA_VERSION` is the one this
trajkit writes. A report without it was written before the schema (version 0, every bench until issue 25): it is read
as version 0 when its keys fit (the keys written since have defaults), and refused, naming the first key that does
not fit, when they do not. A report of a newer trajkit (schema_version above SCHEMA_VERSION) is refused whole. A
foreign JSON (an evaluation.json, `{}`, `[]`) is one line naming the file and its first offending key. Unknown keys
are errors (as in every typed check of trajkit.core.config): a new key is a new schema version.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    FiniteFloat,
    PrivateAttr,
    ValidationError,
    create_model,
    model_validator,
)

from trajkit.core.config import describe
from trajkit.core.errors import TrajkitError
from trajkit.core.io import json_safe
from trajkit.eval.evaluation import METRICS

SCHEMA_VERSION = 1
"""The bench report's version this trajkit writes (1: the keys of version 0 with `schema_version` first)."""

REPORT_FILE = "table1.json"
"""The report's name in a bench's --out folder."""


class _Strict(BaseModel):
    """Unknown keys are errors."""

    model_config = ConfigDict(extra="forbid")


class _ResultKeys(_Strict):
    """One summary row: a model on a dataset (or held-out group) at a horizon, for a group of targets."""

    model: str
    display: str | None = None
    horizon: int = Field(ge=1)
    obs: int | None = Field(default=None, ge=1)
    dataset: str
    group: str
    generative: bool | None = None  # since issue 22: a deterministic model's ADE/FDE is its one prediction
    agents: int | None = Field(default=None, ge=0)


BenchResult = create_model("BenchResult", __base__=_ResultKeys, __doc__=_ResultKeys.__doc__,
                           **{m: (FiniteFloat | None, None) for m in METRICS})
"""A result row: its keys, then one finite number or null per metric of trajkit.eval.evaluation.METRICS (metres,
nats or rates)."""


class BenchTiming(_Strict):
    """How one model was had for one horizon and fold (trained, cached or pretrained) and scored."""

    model: str
    horizon: int
    obs: int | None = None
    held_out: str | None = None
    cache_dir: str | None = None  # none for a pretrained name
    pretrained: bool | None = None
    cached: bool
    fit_s: float | None = None
    load_s: float | None = None
    epochs: int | None = None
    train_windows: int | None = None
    val_windows: int | None = None
    train_windows_per_s: float | None = None
    eval_s: float
    test_windows: int


class BenchReport(_Strict):
    """A `trajkit bench` run: its settings, one row per model, horizon, dataset and group of targets, and its
    timings. The keys are in the order bench writes them."""

    schema_version: int = Field(default=0, ge=0)  # absent: a report from before the schema (version 0)
    data: str
    data_hash: str = ""
    grid_hz: float | None = None
    protocol: str
    paper_departures: list[str] | None = None
    folds: dict[str, list[str]] = {}
    quick: bool = False
    epochs: int | None = None
    max_train_windows: int | None = None
    max_val_windows: int | None = None
    max_test_windows: int | None = None
    k: int = Field(ge=0)
    models: list[str] = []
    obs: int | None = None
    deterministic: list[str] = []
    robot_future: str = "actual"
    robot_radius: float | None = None
    person_radius: float | None = None
    horizons: list[int] = []
    results: list[BenchResult]  # type: ignore[valid-type]
    timings: list[BenchTiming] = []
    _path: Path = PrivateAttr(default=Path(REPORT_FILE))

    @model_validator(mode="before")
    @classmethod
    def _readable_version(cls, data: Any) -> Any:
        """A report of a newer trajkit is refused before its keys are looked at: they may mean something else."""
        v = data.get("schema_version") if isinstance(data, dict) else None
        if isinstance(v, int) and not isinstance(v, bool) and v > SCHEMA_VERSION:
            raise ValueError(f"schema_version {v} is of a newer trajkit (this one reads 0 to {SCHEMA_VERSION}); read "
                             "it with that trajkit, or rerun `trajkit bench` with this one")
        return data

    @property
    def path(self) -> Path:
        """The file the report was read from (`load_report`), or table1.json for one built in memory."""
        return self._path

    @classmethod
    def build(cls, fields: dict[str, Any]) -> BenchReport:
        """The report `trajkit bench` writes, from its fields (NaN as null, numpy scalars as numbers), checked by
        the same JSON validation a reader applies, so what bench writes the merge reads."""
        text = json.dumps(json_safe({"schema_version": SCHEMA_VERSION, **fields}))
        return cls.model_validate_json(text, strict=True)

    def json_text(self) -> str:
        """The report as table1.json holds it: indented JSON in the order of the keys, without keys it was built
        without (a timing's keys depend on how the model was had)."""
        return json.dumps(self.model_dump(mode="json", exclude_unset=True), indent=2) + "\n"


def report_file(path: str | Path) -> Path:
    """The report file of `path`: a bench's --out folder (its table1.json) or the report itself; anything that is
    neither a folder nor a file (/dev/null, a pipe) is an error naming it."""
    p = Path(path)
    if p.exists() and not p.is_dir() and not p.is_file():  # (/dev/null, a pipe: not "no report in a folder")
        raise TrajkitError(f"{p}: not a bench report, neither a folder nor a file (give a `trajkit bench --out` "
                           f"folder or its {REPORT_FILE})")
    if p.is_dir() or (not p.is_file() and p.suffix != ".json"):
        p = p / REPORT_FILE
    return p


def load_report(path: str | Path) -> BenchReport:
    """A bench report: `path` is its table1.json or the bench's --out folder. A missing, unreadable, foreign, newer
    or malformed report is one TrajkitError line naming the file and the first offending key."""
    p = report_file(path)
    try:
        text = p.read_text()
        data = json.loads(text)
    except FileNotFoundError:
        raise TrajkitError(f"{p}: no bench report there (run `trajkit bench --out {p.parent}` first)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TrajkitError(f"{p}: not a readable bench report ({exc})") from None
    if not isinstance(data, dict):
        raise TrajkitError(f"{p}: not a bench report: expected a JSON object (with schema_version, data, protocol, "
                           f"k, results), got {type(data).__name__} {str(data)[:40]}")
    try:
        report = BenchReport.model_validate_json(text, strict=True)
    except ValidationError as e:
        hint = ("" if "schema_version" in data else
                " (it has no schema_version: a foreign JSON, or a report of an older trajkit; rerun `trajkit bench` "
                "to regenerate it)")
        raise TrajkitError(f"{p}: not a valid bench report: {describe(e)}{hint}") from None
    report._path = p
    return report
