"""Commands over the model zoo: train, evaluate, bench, curves, table1, models, package-pretrained."""

from __future__ import annotations

import click

from trajkit.cli.base import DEVICE, MODEL_HELP, main, ranged
from trajkit.core.errors import TrajkitError

SELECT_CHOICES = ("val_loss", "rollout_ade", "rollout_fde", "rollout_nll")
"""The choices of `train --select` (trajkit.models.rollout_val.SELECT_CHOICES; not imported here: it needs torch,
and every command would then pay for importing it; tests/test_rollout_val.py holds the two equal)."""


@main.command("train")
@click.option("--model", "model_name", required=True, help="Registered model name (see `trajkit models`).")
@click.option("--data", required=True, type=click.Path(path_type=str), help="Table folder written by `trajkit run`.")
@click.option("--obs", "obs_len", type=ranged("obs"), default=12, show_default=True, help="Observed grid steps.")
@click.option("--pred", "pred_len", type=ranged("pred"), default=8, show_default=True, help="Predicted grid steps.")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Folder for the model, checkpoint, log.")
@click.option("--config", "config_path", type=click.Path(path_type=str), default=None,
              help="Zoo config TOML (default zoo/<model>.toml).")
@click.option("--epochs", type=ranged("epochs"), default=None, help="Override [train] epochs.")
@click.option("--batch-size", type=ranged("batch_size"), default=None, help="Override [train] batch_size.")
@click.option("--max-train-windows", type=ranged("max_train_windows"), default=None,
              help="Train on at most this many windows (seeded).")
@click.option("--max-val-windows", type=ranged("max_val_windows"), default=None,
              help="Override [train] max_val_windows: validate on at most this many windows (seeded).")
@click.option("--select", type=click.Choice(list(SELECT_CHOICES)), default=None,
              help="Override [train] select: the validation metric that keeps the checkpoint (val_loss: "
                   "teacher-forced; rollout_*: the mean-feedback roll-out, as `trajkit evaluate` scores it).")
@click.option("--seed", type=ranged("seed"), default=0, show_default=True)
@click.option("--device", type=DEVICE, default="cpu", show_default=True, help="cpu, cuda or cuda:N.")
@click.option("--workers", type=ranged("workers"), default=None,
              help="Override [train] workers: processes training data-parallel on the CPU, one thread each (e.g. "
                   "the number of cores); the same curve as one process up to float summation order.")
@click.option("--resume", is_flag=True, help="Continue from --out/checkpoint.pt.")
@click.option("--ddp", is_flag=True,
              help="Run as one rank of a torchrun launch (torchrun --nproc-per-node N [--nnodes M ...] -m trajkit "
                   "train ... --ddp): gloo on the CPU, nccl with --device cuda; rank 0 writes --out.")
@click.option("--lazy", is_flag=True,
              help="Keep the table on disk: index it in one streaming pass, read scenes a buffer at a time (tables "
                   "larger than memory; batches shuffled within a buffer of scenes, docs/scaling.md).")
@click.option("--buffer-rows", type=ranged("buffer_rows"), default=None,
              help="With --lazy: rows of scenes held at once (default 2,000,000, about 80 MB).")
def train_cmd(model_name: str, data: str, obs_len: int, pred_len: int, out: str, config_path: str | None,
              epochs: int | None, batch_size: int | None, max_train_windows: int | None,
              max_val_windows: int | None, select: str | None, seed: int, device: str, workers: int | None,
              resume: bool, ddp: bool, lazy: bool, buffer_rows: int | None) -> None:
    """Train a zoo model on the non-test folds of a table folder and save it to --out."""
    from trajkit.app import train_named

    summary = train_named(model_name, data, obs_len, pred_len, out, config_path=config_path, epochs=epochs,
                          batch_size=batch_size, max_train_windows=max_train_windows,
                          max_val_windows=max_val_windows, select=select, seed=seed, device=device,
                          resume=resume, ddp=ddp, lazy=lazy, buffer_rows=buffer_rows, workers=workers)
    if summary:  # (empty on the ranks of a --ddp run other than 0)
        click.echo(summary)


ROBOT_FUTURES = ("actual", "cv", "goal")
"""The choices of --robot-future (trajkit.eval.robot_futures.ROBOT_FUTURES; not imported here: it needs torch)."""
ROBOT_FUTURE_HELP = ("The robot future the models predict with: actual (the window's own), cv (constant velocity from "
                     "its last two present observed steps), goal (a straight line at constant speed to its actual "
                     "end position); a window without what cv or goal needs keeps its actual future.")
ROBOT_RADIUS_HELP = "Metres: a predicted agent within this distance of the robot's actual future collides with it."


@main.command("evaluate")
@click.option("--model-dir", "--model", "model_dir", required=True, type=click.Path(path_type=str),
              help=MODEL_HELP)
@click.option("--data", required=True, type=click.Path(path_type=str), help="Table folder written by `trajkit run`.")
@click.option("--split", type=click.Choice(["test", "val", "train", "all"]), default="test", show_default=True,
              help="test, val, train: the training splits (windows inside the folds); all: every window of the "
                   "table, across fold boundaries (a model that never saw it).")
@click.option("--obs", "obs_len", type=ranged("obs"), default=None,
              help="Observed steps of a model loaded by name without weights (ctrv; default 20).")
@click.option("--pred", "pred_len", type=ranged("pred"), default=None,
              help="Predicted steps of a model loaded by name without weights (ctrv; default 12).")
@click.option("--k", type=ranged("k"), default=20, show_default=True,
              help="Samples of a generative model (its ADE/FDE their mean, minADE/minFDE their best); a deterministic "
                   "model is scored on its one prediction.")
@click.option("--max-windows", type=ranged("max_windows"), default=None,
              help="Evaluate at most this many windows (seeded).")
@click.option("--seed", type=ranged("seed"), default=0, show_default=True,
              help="Seed of the window subsample (--max-windows) and of the samples.")
@click.option("--out", type=click.Path(path_type=str), default=None, help="Also write evaluation.{md,csv,json} here.")
@click.option("--device", type=DEVICE, default="cpu", show_default=True,
              help="Where the model predicts (cpu, cuda, cuda:N).")
@click.option("--robot-future", type=click.Choice(ROBOT_FUTURES), default="actual", show_default=True,
              help=ROBOT_FUTURE_HELP)
@click.option("--robot-radius", type=ranged("robot_radius"), default=0.5, show_default=True, help=ROBOT_RADIUS_HELP)
def evaluate_cmd(model_dir: str, data: str, split: str, obs_len: int | None, pred_len: int | None, k: int,
                 max_windows: int | None, seed: int, out: str | None, device: str, robot_future: str,
                 robot_radius: float) -> None:
    """Evaluate a trained model (ADE, FDE, NLL, minADE/minFDE, collisions by dataset, agent type and close range)."""
    from trajkit.app import evaluate_named
    from trajkit.models.pretrained import DEFAULT_HORIZON

    horizon = None
    if obs_len is not None or pred_len is not None:
        horizon = (obs_len or DEFAULT_HORIZON[0], pred_len or DEFAULT_HORIZON[1])
    click.echo(evaluate_named(model_dir, data, split=split, k=k, max_windows=max_windows, seed=seed, out=out,
                              device=device, robot_future=robot_future, robot_radius=robot_radius,
                              horizon=horizon), nl=False)


@main.command("bench")
@click.option("--models", "models_spec", default="all", show_default=True,
              help="'all' or names separated by commas; a pretrained name (rrnn_vel@citr_h12) is scored as shipped, "
                   "at its own horizon, not trained.")
@click.option("--data", required=True, type=click.Path(path_type=str), help="Table folder written by `trajkit run`.")
@click.option("--horizons", "--pred", "horizons", default="8,12,20", show_default=True,
              help="Prediction horizons (grid steps), separated by commas; without --obs each must be one of the "
                   "paper's (8, 12, 20), observed for 12, 20, 32 steps.")
@click.option("--obs", type=ranged("obs"), default=None,
              help="Observed steps (any horizon then), e.g. --obs 8 --pred 12.")
@click.option("--protocol", type=click.Choice(["folds", "leave-one-out", "paper"]), default="folds", show_default=True,
              help="folds: test on each table's test fold (the paper's split); paper: folds with the paper's "
                   "training settings (each zoo config's [train] as is: 100 epochs for the paper rows) and k >= 1 "
                   "sampled roll-outs, any override recorded; leave-one-out: the ETH/UCY benchmark (train on the "
                   "other scene groups, test on each group).")
@click.option("--quick", is_flag=True, help="Small preset CI can afford (seconds per model); still trains for real.")
@click.option("--out", default="out/bench", show_default=True, type=click.Path(path_type=str))
@click.option("--cache", default=None, type=click.Path(path_type=str), help="Trained-model cache (default OUT/models).")
@click.option("--seed", type=ranged("seed"), default=0, show_default=True)
@click.option("--device", type=DEVICE, default="cpu", show_default=True, help="cpu, cuda or cuda:N.")
@click.option("--epochs", type=ranged("epochs"), default=None, help="Override every model's training epochs.")
@click.option("--max-train-windows", type=ranged("max_train_windows"), default=None,
              help="Override every model's training-window cap.")
@click.option("--max-val-windows", type=ranged("max_val_windows"), default=None,
              help="Override every model's validation-window cap (a seeded draw).")
@click.option("--max-test-windows", type=ranged("max_test_windows"), default=None,
              help="Score a seeded draw of at most this many test windows per horizon (default: all; --quick: 128).")
@click.option("--k", type=ranged("k"), default=20, show_default=True,
              help="Sampled roll-outs per window of a generative model: its ADE/FDE are their mean, minADE/minFDE "
                   "their best (0: no sampling; tables then lead with the mean-feedback ADE/FDE). A deterministic "
                   "model is scored on its one prediction whatever k is.")
@click.option("--workers", type=ranged("workers"), default=None,
              help="Train every model data-parallel over this many local processes (default: each config's, 1).")
@click.option("--robot-future", type=click.Choice(ROBOT_FUTURES), default="actual", show_default=True,
              help=ROBOT_FUTURE_HELP)
@click.option("--robot-radius", type=ranged("robot_radius"), default=0.5, show_default=True, help=ROBOT_RADIUS_HELP)
def bench_cmd(models_spec: str, data: str, horizons: str, obs: int | None, protocol: str, quick: bool, out: str,
              cache: str | None, seed: int, device: str, epochs: int | None, max_train_windows: int | None,
              max_val_windows: int | None, max_test_windows: int | None, k: int, workers: int | None,
              robot_future: str, robot_radius: float) -> None:
    """Train or load every model for every horizon and print the paper's Table 1 (also written as MD, CSV, JSON)."""
    from trajkit.eval.benchmark import BenchConfig, parse_horizons, parse_models, run_bench, timings_markdown

    cfg = BenchConfig(data=data, models=parse_models(models_spec),
                      horizons=parse_horizons(horizons, any_length=obs is not None), quick=quick, out=out, cache=cache,
                      seed=seed, device=device, epochs=epochs, max_train_windows=max_train_windows, obs=obs,
                      protocol=protocol, max_val_windows=max_val_windows, max_test_windows=max_test_windows, k=k,
                      workers=workers, robot_future=robot_future, robot_radius=robot_radius)
    report = run_bench(cfg)
    click.echo(report["markdown"])
    click.echo(timings_markdown(report["timings"]))
    click.echo(f"written: {out}/table1.md, table1.csv, table1.json")


@main.command("curves")
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--out", required=True, type=click.Path(path_type=str), help="PNG file to write.")
@click.option("--title", default="", help="Figure title.")
def curves_cmd(runs: tuple[str, ...], out: str, title: str) -> None:
    """Learning curves of trained runs (a `trajkit train --out` folder, a bench cache such as out/bench/models, or a
    bench report out/bench/table1.json): one PNG, and a Markdown table of whether each run converged."""
    from trajkit.eval.curves import find_runs, plot_runs, summary_markdown

    found = find_runs(list(runs))
    plot_runs(found, out, title)
    click.echo(summary_markdown(found))
    click.echo(f"\nwritten: {out}")


@main.command("table1")
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=str))
@click.option("--out", default=None, type=click.Path(path_type=str), help="Markdown file to write (else printed).")
def table1_cmd(runs: tuple[str, ...], out: str | None) -> None:
    """Table 1 from several bench runs (their --out folders or table1.json): one row per model, ADE / FDE per
    dataset and horizon, overall and within 5 m of the controlled agent, with each run's budget."""
    from pathlib import Path

    from trajkit.core.io import write_text_atomic
    from trajkit.eval.table1_merge import load_report, merged_markdown

    reports = [load_report(r) for r in runs]
    if out and any(Path(out).resolve() == rep.path.resolve() for rep in reports):
        raise TrajkitError(f"--out {out} is one of the bench reports read; write the table elsewhere")
    md = merged_markdown(reports)
    if out:
        write_text_atomic(out, md)
        click.echo(f"written: {out}")
    else:
        click.echo(md)


@main.command("models")
@click.option("--pretrained", "list_pretrained", is_flag=True,
              help="List the shipped pretrained weights instead (name, dataset, horizon, test FDE, converged, size).")
def models_cmd(list_pretrained: bool) -> None:
    """List the registered zoo models: the paper's rows, then the labelled variants (what each is built on, and
    whether it is generative, scored on k draws, or deterministic, scored on its one prediction)."""
    from trajkit.models import registry

    if list_pretrained:
        from trajkit.models.pretrained import listing_lines

        click.echo("\n".join(listing_lines()))
        return

    for n in registry.paper_then_variants():
        base = registry.base_of(n)
        kind = "generative" if registry.get(n).generative else "deterministic"
        click.echo(f"{n}\t{registry.get(n).display_name}\t" + ("paper row" if base is None else f"variant of {base}")
                   + f"\t{kind}")


@main.command("package-pretrained")
@click.argument("run_dir", type=click.Path(path_type=str))
@click.option("--name", default=None, help="Pretrained name (default: the run's model@dataset_hH).")
@click.option("--half", is_flag=True,
              help="Store the weights in float16: measured on the run's test split, refused unless ADE and FDE change "
                   "by under 1 mm; the change goes on the card.")
@click.option("--max-windows", type=ranged("max_windows"), default=None,
              help="With --half: measure on at most this many test windows (seeded; default all).")
@click.option("--root", type=click.Path(path_type=str), default=None,
              help="Pretrained folder (default: $TRAJKIT_PRETRAINED, else the package's zoo/pretrained/).")
@click.option("--replace", is_flag=True, help="Replace a pretrained model already shipped under --name.")
def package_pretrained_cmd(run_dir: str, name: str | None, half: bool, max_windows: int | None, root: str | None,
                           replace: bool) -> None:
    """Package a finished campaign run (bench/campaigns/zoo/RUN: model/, eval/evaluation.json, run.json) as pretrained
    weights loadable by name, with card.json and card.md (at most 30 MB of pretrained models in all)."""
    from trajkit.app.pretrained_pack import package_run

    click.echo(package_run(run_dir, name=name, half=half, root=root, max_windows=max_windows, replace=replace))
