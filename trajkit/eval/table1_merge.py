"""Table 1 across bench runs: the reports of several `trajkit bench` runs (one per dataset, or per set of horizons)
merged into one Markdown table, one row per model and ADE / FDE per dataset and horizon, with each run's protocol
and budget beneath. The trained Table 1 of docs/results.md is run in pieces that fit a session (bench/paper_table1.sh);
this puts the pieces back together without retyping a number. Each report is read and checked as a
trajkit.eval.report.BenchReport (an old, newer or foreign JSON is one line naming the file and the key)."""

from __future__ import annotations

from typing import Any

import pandas as pd

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.eval.benchmark import SUMMARY_GROUPS, pair_cell
from trajkit.eval.evaluation import headline
from trajkit.eval.report import BenchReport, load_report
from trajkit.models import registry

__all__ = ["load_report", "merged_markdown"]  # load_report: trajkit.eval.report's, the one reader of table1.json


def _cells(reports: list[BenchReport]) -> pd.DataFrame:
    """One row per (model, dataset, horizon, group) over every report, with the report's ADE/FDE pair; a result that
    two reports both hold is an error naming both."""
    if len({rep.k > 0 for rep in reports}) > 1:
        raise TrajkitError("some reports scored sampled roll-outs (k > 0) and some the mean-feedback roll-out (k = 0): "
                           "their ADE / FDE are different measures; merge reports of one kind")
    rows: list[dict[str, Any]] = []
    seen: dict[tuple[str, str, int, str], str] = {}
    for rep in reports:
        a, b = headline(rep.k)
        for r in rep.results:
            key = (r.model, r.dataset, r.horizon, r.group)
            if key in seen:
                raise TrajkitError(f"{rep.path} and {seen[key]} both hold {key[0]} on {key[1]} at {key[2]} steps "
                                   f"({key[3]}); pass one of them")
            seen[key] = str(rep.path)
            rows.append({"model": r.model, "display": r.display or r.model, "dataset": r.dataset,
                         "horizon": r.horizon, "group": r.group, "ade": getattr(r, a), "fde": getattr(r, b),
                         "agents": r.agents})
    return pd.DataFrame(rows)


def merged_markdown(reports: list[BenchReport], groups: tuple[str, ...] = SUMMARY_GROUPS) -> str:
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
        dep = rep.paper_departures
        budget = [f"{v} {k.replace('_', ' ')}" for k, v in (("epochs", rep.epochs),
                                                             ("max_train_windows", rep.max_train_windows))
                  if v is not None]
        if rep.quick:
            budget.append("quick preset")
        sets = sorted({r.dataset for r in rep.results})
        horizons = sorted({r.horizon for r in rep.results})
        lines.append(f"- `{rep.path}`: {', '.join(sets)}, horizons {', '.join(map(str, horizons))}, protocol "
                     f"{rep.protocol}, k = {rep.k}" + (f", {', '.join(budget)}" if budget else "")
                     + (f"; departures from the paper's settings: {', '.join(dep)}" if dep else ""))
    return "\n".join(parts) + "\n" + "\n".join(lines) + "\n"
