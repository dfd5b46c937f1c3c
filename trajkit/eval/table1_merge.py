"""Table 1 across bench runs: the reports of several `trajkit bench` runs (one per dataset, or per set of horizons)
merged into one Markdown table, one row per model and ADE / FDE per dataset and horizon, with each run's protocol
and budget beneath. The trained Table 1 of docs/results.md is run in pieces that fit a session (bench/paper_table1.sh);
this puts the pieces back together without retyping a number."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pandas as pd

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.eval.benchmark import SUMMARY_GROUPS, pair_cell
from trajkit.eval.evaluation import headline
from trajkit.models import registry

NEEDED = ("results", "k", "data", "protocol")
"""The keys of a bench report this table reads."""
RESULT_KEYS = ("model", "dataset", "horizon", "group")
"""The keys of each of its results."""


def _whole(value: Any) -> bool:
    """Whether a JSON value is a whole number (an int, and not a bool, which Python counts as one)."""
    return isinstance(value, int) and not isinstance(value, bool)


def load_report(path: str | Path) -> dict[str, Any]:
    """A bench report: `path` is its table1.json or the bench's --out folder. A missing or malformed report is a
    TrajkitError naming the file (and the key)."""
    p = Path(path)
    if p.exists() and not p.is_dir() and not p.is_file():  # (/dev/null, a pipe: not "no report in a folder")
        raise TrajkitError(f"{p}: not a bench report, neither a folder nor a file (give a `trajkit bench --out` "
                           "folder or its table1.json)")
    if p.is_dir() or (not p.is_file() and p.suffix != ".json"):
        p = p / "table1.json"
    try:
        report = json.loads(p.read_text())
    except FileNotFoundError:
        raise TrajkitError(f"{p}: no bench report there (run `trajkit bench --out {p.parent}` first)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TrajkitError(f"{p}: not a readable bench report ({exc})") from None
    if not isinstance(report, dict):
        raise TrajkitError(f"{p}: not a bench report (a JSON object with {', '.join(NEEDED)})")
    missing = [k for k in NEEDED if k not in report]
    if missing:
        raise TrajkitError(f"{p}: not a bench report, key {missing[0]!r} is missing")
    if not _whole(report["k"]):
        raise TrajkitError(f"{p}: key 'k' must be a whole number, got {report['k']!r}")
    if not isinstance(report["results"], list):
        raise TrajkitError(f"{p}: key 'results' must be a list of results")
    for i, r in enumerate(report["results"]):
        if not isinstance(r, dict):
            raise TrajkitError(f"{p}: results[{i}] is not an object")
        lacks = [k for k in RESULT_KEYS if k not in r]
        if lacks:
            raise TrajkitError(f"{p}: results[{i}] lacks {lacks[0]!r}")
        for key in ("model", "dataset", "group"):
            if not isinstance(r[key], str):
                raise TrajkitError(f"{p}: results[{i}]: {key!r} must be a string, got {r[key]!r}")
        if not _whole(r["horizon"]):
            raise TrajkitError(f"{p}: results[{i}]: 'horizon' must be a whole number, got {r['horizon']!r}")
        for key in headline(report["k"]):
            v = r.get(key)
            if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)):
                raise TrajkitError(f"{p}: results[{i}]: {key!r} must be a finite number or null, got {v!r}")
        if r.get("agents") is not None and not _whole(r["agents"]):
            raise TrajkitError(f"{p}: results[{i}]: 'agents' must be a whole number, got {r['agents']!r}")
    dep = report.get("paper_departures")
    if dep is not None and not (isinstance(dep, list) and all(isinstance(d, str) for d in dep)):
        raise TrajkitError(f"{p}: key 'paper_departures' must be a list of strings, got {dep!r}")
    report["_path"] = str(p)
    return report


def _cells(reports: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per (model, dataset, horizon, group) over every report, with the report's ADE/FDE pair; a result that
    two reports both hold is an error naming both."""
    if len({int(rep["k"]) > 0 for rep in reports}) > 1:
        raise TrajkitError("some reports scored sampled roll-outs (k > 0) and some the mean-feedback roll-out (k = 0): "
                           "their ADE / FDE are different measures; merge reports of one kind")
    rows: list[dict[str, Any]] = []
    seen: dict[tuple[str, str, int, str], str] = {}
    for rep in reports:
        a, b = headline(int(rep["k"]))
        for r in rep["results"]:
            key = (r["model"], r["dataset"], int(r["horizon"]), r["group"])
            if key in seen:
                raise TrajkitError(f"{rep['_path']} and {seen[key]} both hold {key[0]} on {key[1]} at {key[2]} steps "
                                   f"({key[3]}); pass one of them")
            seen[key] = rep["_path"]
            rows.append({"model": r["model"], "display": r.get("display") or r["model"], "dataset": r["dataset"],
                         "horizon": key[2], "group": r["group"], "ade": r.get(a), "fde": r.get(b),
                         "agents": r.get("agents")})
    return pd.DataFrame(rows)


def merged_markdown(reports: list[dict[str, Any]], groups: tuple[str, ...] = SUMMARY_GROUPS) -> str:
    """One table per group of targets (all, and close to the controlled agent where a dataset has one): a row per
    model (the paper's rows, then the labelled variants), ADE / FDE (m) per dataset and horizon, and the number of
    targets each column averages over; then each run's protocol and budget."""
    df = _cells(reports)
    if df.empty:
        raise TrajkitError("the bench reports hold no results")
    datasets = list(dict.fromkeys(df["dataset"]))
    order = [n for n in registry.paper_then_variants() if n in set(df["model"])]
    order += sorted(set(df["model"]) - set(order))
    parts = []
    for g in groups:
        sel = df[df["group"] == g]
        if sel.empty:
            continue
        cols = [(ds, h) for ds in datasets for h in sorted(sel.loc[sel["dataset"] == ds, "horizon"].unique())]
        rows = []
        for name in order:
            shown = df.loc[df["model"] == name, "display"].iloc[0]
            row = [registry.get(name).display_name if name in registry.names() else shown]
            for ds, h in cols:
                row.append(pair_cell(sel[(sel["model"] == name) & (sel["dataset"] == ds) & (sel["horizon"] == h)]))
            if any(c != "–" for c in row[1:]):
                rows.append(row)
        counts = ["targets"]
        for ds, h in cols:
            n = pd.to_numeric(sel.loc[(sel["dataset"] == ds) & (sel["horizon"] == h), "agents"], errors="coerce").max()
            counts.append("–" if pd.isna(n) else f"{int(n):,}")
        rows.append(counts)
        header = ["Model", *(f"{ds} {h}" for ds, h in cols)]
        parts.append(f"ADE / FDE (m), targets: {g}\n\n"
                     + markdown.table(header, rows, align=["---"] + ["---:"] * len(cols), fmt=str))
    lines = ["Runs (each cell comes from one; ADE / FDE is a generative model's mean of k roll-outs feeding back "
             "draws when k > 0, the mean-feedback roll-out when k = 0; in reports since issue 22 a deterministic "
             "model's (CTRV, RED; each result's `generative`) one prediction either way: docs/metrics.md):"]
    for rep in reports:
        dep = rep.get("paper_departures")
        budget = [f"{rep[k]} {k.replace('_', ' ')}" for k in ("epochs", "max_train_windows") if rep.get(k) is not None]
        if rep.get("quick"):
            budget.append("quick preset")
        sets = sorted({r["dataset"] for r in rep["results"]})
        horizons = sorted({int(r["horizon"]) for r in rep["results"]})
        lines.append(f"- `{rep['_path']}`: {', '.join(sets)}, horizons {', '.join(map(str, horizons))}, protocol "
                     f"{rep['protocol']}, k = {rep['k']}" + (f", {', '.join(budget)}" if budget else "")
                     + (f"; departures from the paper's settings: {', '.join(dep)}" if dep else ""))
    return "\n".join(parts) + "\n" + "\n".join(lines) + "\n"
