"""Learning curves: the per-epoch training and validation losses that training records beside every trained model
(`train_log.jsonl`, by `trajkit train` and in each model folder of a bench cache), drawn as one matplotlib figure
with a Markdown summary, so that a reader sees whether each run had converged when it stopped."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trajkit.core import markdown
from trajkit.core.errors import TrajkitError
from trajkit.core.io import atomic_path
from trajkit.models.training import LOG_FILE


@dataclass
class Run:
    """One training run's log: its label (the model folder's name) and its epochs."""

    label: str
    epochs: list[dict[str, Any]]

    @property
    def best(self) -> dict[str, Any]:
        """The epoch with the lowest validation loss."""
        return min(self.epochs, key=lambda e: e["val_loss"])

    @property
    def still_improving(self) -> bool:
        """Whether the best validation loss came at the last epoch: the run had not converged when it stopped."""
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
    try:
        timings = json.loads(path.read_text())["timings"]
        dirs = [(t, Path(t["cache_dir"])) for t in timings]
    except (ValueError, KeyError, TypeError):
        raise TrajkitError(f"{path}: not a trajkit bench report (table1.json with timings)") from None
    runs = []
    for t, d in dirs:
        if (d / LOG_FILE).is_file():
            run = read_run(d)
            run.label = f"{t['model']} h{t['horizon']}" + (f" {t['held_out']}" if t.get("held_out") else "")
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


def summary_markdown(runs: list[Run]) -> str:
    """One row per run: epochs, best epoch and validation loss, last validation loss, and whether it converged."""
    rows = [[r.label, len(r.epochs), r.best["epoch"], f"{r.best['val_loss']:.3f}", f"{r.epochs[-1]['val_loss']:.3f}",
             "not yet: best at the last epoch" if r.still_improving else "validation stopped improving"]
            for r in runs]
    return markdown.table(["run", "epochs", "best epoch", "best val loss", "last val loss", "converged?"], rows,
                          align=["---", "---:", "---:", "---:", "---:", "---"], fmt=str)


def plot_runs(runs: list[Run], out: str | Path, title: str = "") -> Path:
    """One panel per run (training and validation loss per epoch, the best epoch marked), written atomically as a
    PNG to `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    cols = min(3, len(runs))
    rows = -(-len(runs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, r in zip(axes.flat, runs, strict=False):
        ep = [e["epoch"] for e in r.epochs]
        ax.plot(ep, [e["train_loss"] for e in r.epochs], label="train", color="tab:blue")
        ax.plot(ep, [e["val_loss"] for e in r.epochs], label="validation", color="tab:orange")
        ax.plot([r.best["epoch"]], [r.best["val_loss"]], "o", color="tab:orange")
        ax.set_title(r.label if len(r.label) <= 40 else r.label[:37] + "...", fontsize=8)
        ax.set_xlabel("epoch")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel("loss (NLL)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(runs):]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return out
