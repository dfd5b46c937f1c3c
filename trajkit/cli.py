"""The `trajkit` command: pipelines, the model zoo, benchmarks. A user's mistake is one clear line, no traceback."""

from __future__ import annotations

import sys
from typing import Any

import click

from trajkit.errors import TrajkitError

EXIT_USER_ERROR = 2


class _Group(click.Group):
    """A click group that turns TrajkitError (bad input, bad usage) into a one-line message and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except TrajkitError as e:
            click.echo(f"trajkit: error: {e}", err=True)
            sys.exit(EXIT_USER_ERROR)
        except KeyboardInterrupt:
            click.echo("trajkit: interrupted; no partial output was left", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="trajkit")
def main() -> None:
    """trajkit: trajectory data pipelines and a model zoo (ResponseRNN, RED, CTRV, Social-LSTM)."""


# --- pipelines --------------------------------------------------------------------------------------------------


# --- ARATH: simulate, fuse-lidar, eval-tracks -------------------------------------------------------------------


@main.group()
def simulate() -> None:
    """Simulators that record bags with ground truth."""


@simulate.command("herd")
@click.option("--out", "out", required=True, type=click.Path(), help="bag to write (.bag for ROS1, a folder for ROS2)")
@click.option("--cows", default=40, show_default=True, help="number of cows (20-150 typical)")
@click.option("--duration", default=120.0, show_default=True, help="seconds to simulate")
@click.option("--seed", default=0, show_default=True)
@click.option("--beams", default=16, show_default=True, type=click.Choice(["16", "32"]), help="LiDAR beams")
@click.option("--format", "fmt", default="ros1", show_default=True, type=click.Choice(["ros1", "ros2"]))
@click.option("--storage", default="mcap", show_default=True, type=click.Choice(["mcap", "sqlite3"]),
              help="ROS2 storage plugin")
@click.option("--response", default="flight_zone", show_default=True, help="cow response model (flight_zone, none)")
def simulate_herd_cmd(out: str, cows: int, duration: float, seed: int, beams: str, fmt: str, storage: str,
                      response: str) -> None:
    """Simulate a herd around a driving robot and record LiDAR, camera detections, odometry, tf and truth."""
    from trajkit.simulate import HerdConfig, simulate_herd

    cfg = HerdConfig(n_cows=cows, duration_s=duration, seed=seed, beams=int(beams), response=response)
    s = simulate_herd(cfg, out, fmt=fmt, storage=storage)
    click.echo(f"wrote {s['bag']} ({fmt}): {s['scans']} scans, {s['odometry']} odometry, {s['detections']} detections")


@main.command("fuse-lidar")
@click.option("--bag", required=True, type=click.Path(), help="ROS1 .bag or ROS2 bag folder")
@click.option("--out", "out", required=True, type=click.Path(), help="output folder")
@click.option("--spec", default=None, type=click.Path(), help="pipeline spec (default pipelines/arath.toml)")
def fuse_lidar_cmd(bag: str, out: str, spec: str | None) -> None:
    """LiDAR + camera fusion: ground, clusters, tracks, classes -> the canonical 15 Hz table."""
    import time

    from trajkit.arath import fuse_lidar

    t0 = time.perf_counter()
    res, paths = fuse_lidar(bag, out, spec)
    el = time.perf_counter() - t0
    c = res.meta["counts"]
    click.echo(f"{res.n_scans} scans in {el:.1f} s ({res.n_scans / el:.0f} scans/s); "
               f"{c['written_tracks']} tracks written of {c['confirmed_tracks']} confirmed")
    click.echo(f"wrote {paths['table']} and {paths['scan_tracks']}")


@main.command("eval-tracks")
@click.option("--bag", required=True, type=click.Path(), help="the simulated bag (with /truth topics)")
@click.option("--tracks", "tracks", required=True, type=click.Path(), help="the fuse-lidar output folder")
@click.option("--spec", default=None, type=click.Path(), help="pipeline spec (default pipelines/arath.toml)")
@click.option("--match", "match_m", default=1.0, show_default=True, help="match distance (m)")
@click.option("--min-returns", default=10, show_default=True,
              help="true cows with fewer LiDAR returns in a scan are don't-care there (0: all cows count)")
@click.option("--report", default=None, type=click.Path(), help="also write the metrics as a Markdown table here")
def eval_tracks_cmd(bag: str, tracks: str, spec: str | None, match_m: float, min_returns: int,
                    report: str | None) -> None:
    """Compare fused tracks with the simulator's truth: MOTA, IDF1, ID switches, HOTA, RMSE, class accuracy."""
    from trajkit.arath import load_spec
    from trajkit.io import write_text_atomic
    from trajkit.track_eval import evaluate, format_lines, format_markdown

    m = evaluate(bag, tracks, load_spec(spec), match_m=match_m, min_returns=min_returns)
    click.echo(format_lines(m))
    if report:
        write_text_atomic(report, format_markdown(m, f"Tracks vs truth: {bag}"))
        click.echo(f"wrote {report}")
