"""Learning curves: the per-epoch training and validation losses, and the roll-out validation (mean-feedback
ADE/FDE and NLL, trajkit.models.rollout_val), that training records beside every trained model (`train_log.jsonl`,
by `trajkit train` and in each model folder of a bench cache), drawn as one matplotlib figure with a Markdown
summary, so that a reader sees which epoch was kept, by which metric, and whether each run had converged."""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_path
from trajkit.eval.report import load_report
from trajkit.models.rollout_val import value
from trajkit.models.training import LOG_FILE


@dataclass
class Run:
    """One training run's log: its label (the model folder's name) and its epochs."""

    label: str
    epochs: list[dict[str, Any]]

    @property
    def select(self) -> str:
        """The metric the run kept its checkpoint by (logs from before roll-out validation: the validation loss)."""
        return str(self.epochs[-1].get("select", "val_loss"))

    @property
    def best(self) -> dict[str, Any]:
        """The epoch kept: the lowest `select` metric (the first of equals, as training keeps it)."""
        return min(self.epochs, key=lambda e: value(e, self.select))

    @property
    def has_rollout(self) -> bool:
        """Whether the log records a roll-out validation."""
        return any(e.get("rollout_fde") is not None for e in self.epochs)

    @property
    def still_improving(self) -> bool:
        """Whether the kept epoch is the last: the run had not converged when it stopped."""
        return self.best["epoch"] == self.epochs[-1]["epoch"]


def read_run(folder: Path) -> Run:
    """The run logged in `folder/train_log.jsonl` (labelled by the folder's name without a bench cache key); a
    malformed line is an error naming the file and line."""
    path = folder / LOG_FILE
    epochs = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            e = json.loads(line)
            float(e["train_loss"]), float(e["val_loss"]), int(e["epoch"])
        except (ValueError, KeyError, TypeError):
            raise TrajkitError(f"{path}:{lineno}: not a training-log line (epoch, train_loss, val_loss)") from None
        epochs.append(e)
    if not epochs:
        raise TrajkitError(f"{path}: no epochs logged")
    return Run(label=re.sub(r"-[0-9a-f]{16}$", "", folder.name), epochs=epochs)  # a bench cache key says nothing


def report_runs(path: Path) -> list[Run]:
    """The trained runs of a bench report (`table1.json`): its models' cache folders, labelled by model, horizon and
    held-out group (models without training, such as CTRV, have no log and are skipped)."""
    runs = []
    for t in load_report(path).timings:  # a pretrained name has no cache folder
        if t.cache_dir is not None and (Path(t.cache_dir) / LOG_FILE).is_file():
            run = read_run(Path(t.cache_dir))
            run.label = f"{t.model} h{t.horizon}" + (f" {t.held_out}" if t.held_out else "")
            runs.append(run)
    return runs


def find_runs(paths: list[str | Path]) -> list[Run]:
    """The runs under `paths`: each a run folder (it holds train_log.jsonl), a folder of run folders (a bench
    cache, `OUT/models`, in name order) or a bench report (`table1.json`: the runs it used); an error when a path
    holds none."""
    runs: list[Run] = []
    for p in map(Path, paths):
        if p.is_file() and p.suffix == ".json":
            found_runs = report_runs(p)
            if not found_runs:
                raise TrajkitError(f"{p}: the report's models have no training logs (none was trained)")
            runs.extend(found_runs)
            continue
        if (p / LOG_FILE).is_file():
            runs.append(read_run(p))
            continue
        found = sorted(d for d in p.iterdir() if (d / LOG_FILE).is_file()) if p.is_dir() else []
        if not found:
            raise TrajkitError(f"{p}: no {LOG_FILE} in it or in its sub-folders (give a `trajkit train --out` folder "
                               "or a bench cache such as out/bench/models)")
        runs.extend(read_run(d) for d in found)
    return runs


def _fmt(v: Any) -> str:
    """A logged figure to three decimals; '–' when it is missing."""
    return f"{float(v):.3f}" if isinstance(v, int | float) else "–"


def _convergence(r: Run) -> str:
    """Whether a run converged: stopped by the plateau rule (`converged` logged), still improving, or, for a run
    that is still going or was stopped by other means, how long its kept epoch has stood."""
    if r.epochs[-1].get("converged"):  # the last epoch's: a run resumed under another rule may have gone on
        return "converged (plateau rule)"
    if not math.isfinite(value(r.best, r.select)):  # the lowest is not finite: none is
        return f"no finite {r.select}: no epoch kept"
    if r.still_improving:
        return "not yet: best at the last epoch"
    since = r.epochs[-1]["epoch"] - r.best["epoch"]
    return f"no better in the last {since} epoch{'s' * (since != 1)}"


def summary_markdown(runs: list[Run]) -> str:
    """One row per run: epochs, the metric it kept its checkpoint by, the kept epoch and its value, the last
    epoch's value, the kept epoch's validation loss and roll-out ADE / FDE, and whether it converged."""
    rows = []
    for r in runs:
        b, sel = r.best, r.select
        rows.append([r.label, len(r.epochs), sel, b["epoch"], _fmt(b.get(sel)), _fmt(r.epochs[-1].get(sel)),
                     _fmt(b["val_loss"]), f"{_fmt(b.get('rollout_ade'))} / {_fmt(b.get('rollout_fde'))}",
                     _convergence(r)])
    return markdown.table(["run", "epochs", "kept by", "kept epoch", "kept value", "last value", "val loss (kept)",
                           "roll-out ADE / FDE m (kept)", "converged?"], rows,
                          align=["---", "---:", "---", "---:", "---:", "---:", "---:", "---:", "---"], fmt=str)


def plot_runs(runs: list[Run], out: str | Path, title: str = "") -> Path:
    """One panel per run, written atomically as a PNG to `out`: training and validation loss and the roll-out NLL
    per epoch (left axis, nats), the roll-out ADE and FDE (right axis, metres) where logged, the kept epoch
    marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    cols = min(3, len(runs))
    rows = -(-len(runs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    handles: dict[str, Any] = {}
    for ax, r in zip(axes.flat, runs, strict=False):
        ep = [e["epoch"] for e in r.epochs]
        lines = [ax.plot(ep, [e["train_loss"] for e in r.epochs], label="train loss", color="tab:blue")[0],
                 ax.plot(ep, [e["val_loss"] for e in r.epochs], label="val loss (teacher-forced)",
                         color="tab:orange")[0]]
        if r.has_rollout:
            lines.append(ax.plot(ep, [_nan(e.get("rollout_nll")) for e in r.epochs], "--", color="tab:red",
                                 label="roll-out NLL")[0])
            metres = ax.twinx()
            for key, colour, label in (("rollout_ade", "tab:green", "roll-out ADE (m)"),
                                       ("rollout_fde", "tab:purple", "roll-out FDE (m)")):
                lines.append(metres.plot(ep, [_nan(e.get(key)) for e in r.epochs], ":", marker=".", color=colour,
                                         label=label)[0])
            metres.set_ylabel("metres", fontsize=8)
        ax.axvline(r.best["epoch"], color="grey", lw=0.8, ls="-.")
        handles.update({ln.get_label(): ln for ln in lines})
        ax.set_title((r.label if len(r.label) <= 32 else r.label[:29] + "...") + f" (kept by {r.select})",
                     fontsize=8)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("loss, NLL (nats)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(runs):]:
        ax.set_visible(False)
    axes.flat[0].legend(list(handles.values()), list(handles), fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return out


def _nan(v: Any) -> float:
    """A logged figure as a float, NaN where missing (a gap in the curve)."""
    return float(v) if isinstance(v, int | float) else float("nan")
