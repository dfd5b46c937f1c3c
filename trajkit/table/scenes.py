"""`trajkit scenes TABLE`: a table's scenes with their time spans and whether (and when) a controlled agent is
present, so a user can pick `respond --scene` and `--at` without reading the Parquet files."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from trajkit.core import markdown
from trajkit.table.schema import read_tables

COLUMNS = ("dataset", "scene", "from_s", "to_s", "agents", "types", "controlled", "controlled_from_s",
           "controlled_to_s", "controlled_share")


def scene_list(folder: str | Path) -> pd.DataFrame:
    """One row per scene of the tables in `folder`: its span (s, t = frame / grid rate), agents and their types, and
    the controlled agent's first and last time and the share of the scene's frames it is present in (NaN and
    False without one)."""
    rows = []
    for table in read_tables(folder):
        hz = table.grid_hz
        for (ds, sc), g in table.df.groupby(["dataset", "scene"], sort=True, observed=True):
            ctrl, people = g[g["controlled"]], g[~g["controlled"]]
            frames = g["frame"].nunique()
            rows.append({"dataset": str(ds), "scene": str(sc), "from_s": g["frame"].min() / hz,
                         "to_s": g["frame"].max() / hz, "agents": int(people["agent_id"].nunique()),
                         "types": ", ".join(sorted(set(people["agent_type"].astype(str)))),
                         "controlled": bool(len(ctrl)),
                         "controlled_from_s": ctrl["frame"].min() / hz if len(ctrl) else float("nan"),
                         "controlled_to_s": ctrl["frame"].max() / hz if len(ctrl) else float("nan"),
                         "controlled_share": ctrl["frame"].nunique() / frames if len(ctrl) else 0.0})
    return pd.DataFrame(rows, columns=list(COLUMNS))


def scenes_markdown(df: pd.DataFrame) -> str:
    """The scene list as a Markdown table (times in seconds, 2 decimals), with a count line."""
    with_one = int(df["controlled"].sum())
    head = (f"{len(df)} scene(s), {with_one} with a controlled agent (those `trajkit respond --scene` and `plan` "
            "can vary; `--at` a time inside its span)\n\n")
    return head + markdown.table(list(df.columns), df.itertuples(index=False),
                                 fmt=lambda v: markdown.cell(v, "{:.2f}"))
