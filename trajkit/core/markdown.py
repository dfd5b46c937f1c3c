"""The one Markdown table writer (evaluation, Table 1, timings, track metrics): GitHub tables from rows of cells."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any


def cell(value: Any, floatfmt: str = "{:.3f}") -> str:
    """A value as a table cell: floats through `floatfmt`, anything else as str."""
    return floatfmt.format(value) if isinstance(value, float) else str(value)


def table(header: Sequence[Any], rows: Iterable[Sequence[Any]], align: Sequence[str] | None = None,
          fmt: Callable[[Any], str] = cell) -> str:
    """A GitHub Markdown table: `header`, one line per row (cells through `fmt`), column separators `align`
    ("---" left, "---:" right; default all left). Ends with a newline."""
    header = [str(h) for h in header]
    seps = list(align) if align is not None else ["---"] * len(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(seps) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"
