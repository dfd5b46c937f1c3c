"""`trajkit campaign run|status|report|package`: the resumable training campaign of the trained zoo
(trajkit.app.campaign, trajkit.app.campaign_report, trajkit.app.pretrained_pack)."""

from __future__ import annotations

import click

from trajkit.cli.base import DEVICE, main, ranged


@main.group()
def campaign() -> None:
    """A resumable list of training runs, each trained until converged, then scored (state on disk)."""


@campaign.command("run")
@click.argument("campaign_file", type=click.Path(path_type=str))
@click.option("--max-runs", type=ranged("max_runs"), default=None, help="Stop after this many runs.")
@click.option("--only", default=None, help="Only the runs whose id (model@dataset_hH_fF_sS) contains this.")
@click.option("--device", type=DEVICE, default="cpu", show_default=True,
              help="Train on this device (cpu, cuda or cuda:N); a GPU run trains in one process (workers = 1).")
@click.option("--workers", type=ranged("workers"), default=None,
              help="CPU processes per run, in place of the grids' train.workers (how a run uses the machine, not "
                   "what it learns).")
def campaign_run(campaign_file: str, max_runs: int | None, only: str | None, device: str,
                 workers: int | None) -> None:
    """Train and score every run not yet done, in order, resuming a stopped run from its last checkpoint."""
    from trajkit.app.campaign import run_campaign

    click.echo(run_campaign(campaign_file, max_runs=max_runs, only=only, device=device, workers=workers), nl=False)


@campaign.command("status")
@click.argument("campaign_file", type=click.Path(path_type=str))
def campaign_status(campaign_file: str) -> None:
    """Every run's state (done, running, stopped, left), its steps and wall time, and the estimated time left."""
    from trajkit.app.campaign import status

    click.echo(status(campaign_file), nl=False)


@campaign.command("report")
@click.argument("campaign_file", type=click.Path(path_type=str))
@click.option("--out", "out", required=True, type=click.Path(path_type=str),
              help="Folder for results.md, results.json and curves_<dataset>.png (replaced whole).")
def campaign_report(campaign_file: str, out: str) -> None:
    """The finished runs' test results per dataset and horizon, seed intervals, the robot ablation and learning
    curves, written into --out as one unit."""
    from trajkit.app.campaign_report import report

    click.echo(report(campaign_file, out), nl=False)


@campaign.command("package")
@click.argument("campaign_file", type=click.Path(path_type=str))
@click.option("--half", is_flag=True,
              help="Store weights as float16; a model whose measured test change is 1 mm or more is refused, and then "
                   "nothing is packaged.")
@click.option("--max-windows", type=ranged("max_windows"), default=None,
              help="With --half: test windows the change is measured on (seeded draw).")
@click.option("--root", default=None, type=click.Path(path_type=str),
              help="Pretrained folder (default: $TRAJKIT_PRETRAINED, else the package's zoo/pretrained/).")
def campaign_package(campaign_file: str, half: bool, max_windows: int | None, root: str | None) -> None:
    """Ship every finished learned model of the campaign as pretrained weights by name (model@dataset_hH): of several
    seeds, the one with the best roll-out validation."""
    from trajkit.app.pretrained_pack import package_campaign

    click.echo(package_campaign(campaign_file, half=half, root=root, max_windows=max_windows), nl=False)
