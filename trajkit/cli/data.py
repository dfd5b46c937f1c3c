"""Commands over data: pipelines (`run`), a table's scenes (`scenes`), the demo, the herd simulator's bags, LiDAR
fusion and track scoring."""

from __future__ import annotations

import click

from trajkit.cli.base import csv_list, executor_options, main, ranged, simulate


@main.command("run")
@click.argument("spec")
@click.option("--root", "--sdd-root", "root", required=True, type=click.Path(),
              help="Dataset root (SDD: the folder holding H_SDD.txt).")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder for the table.")
@click.option("--scenes", "--videos", "scenes", default=None,
              help="Comma-separated scenes (SDD videos, e.g. hyang_7,quad_0), or 'all' for every scene under the root; "
              "default: the spec's list where present, else every scene under the root.")
@click.option("--skip-missing", is_flag=True, help="Skip listed scenes that are missing (counted in metadata).")
@click.option("--on-bad-line", type=click.Choice(["error", "skip"]), default=None,
              help="Malformed lines: stop with an error naming the line (default) or skip and count them.")
@executor_options("Where sources are read: in this process, or one source per task on a local process pool or as "
                   "Ray tasks (the same table bytes).")
@click.option("--resume", is_flag=True,
              help="Reuse the sources a failed process or ray run kept under OUT/.partials/ whose input and code "
              "hashes match; read the others.")
def run_cmd(spec: str, root: str, out: str, scenes: str | None, skip_missing: bool, on_bad_line: str | None,
            executor: str, workers: int | None, ray_address: str | None, resume: bool) -> None:
    """Run a dataset pipeline SPEC, a packaged name (sdd) or a spec file, and write one canonical Parquet table."""
    import time

    from trajkit.datasets.pipeline import run_pipeline_table
    from trajkit.datasets.registry import get_reader

    t0 = time.perf_counter()
    path, table = run_pipeline_table(spec, root, out, scenes=csv_list(scenes), skip_missing=skip_missing,
                                     executor=executor, workers=workers, ray_address=ray_address, resume=resume,
                                     say=lambda line: click.echo(line, err=True), on_bad_line=on_bad_line)
    m = table.meta
    click.echo(
        f"wrote {path}: {m['rows']} rows, {table.df['scene'].nunique()} scene(s), "
        f"{table.df.groupby('scene')['agent_id'].nunique().sum()} agents, {time.perf_counter() - t0:.2f} s"
    )
    if "scenes_chosen" in m["pipeline"]:
        read = [src["scene"] for src in m.get("sources", [])]
        click.echo(f"scenes: {m['pipeline']['scenes_chosen']}: {len(read)} read ({', '.join(read)})")
    for line in get_reader(m["pipeline"]["spec"]["pipeline"]["reader"]).summary(m):  # the spec is read once
        click.echo(line)


@main.command("scenes")
@click.argument("table", type=click.Path(path_type=str))
@click.option("--json", "as_json", is_flag=True, help="One JSON record per scene instead of the Markdown table.")
def scenes_cmd(table: str, as_json: bool) -> None:
    """List a table's scenes: time span, agents and types, and when a controlled agent is present (for respond's
    and plan's --scene and --at)."""
    from trajkit.table.scenes import scene_list, scenes_markdown

    df = scene_list(table)
    click.echo(df.to_json(orient="records", indent=1) if as_json else scenes_markdown(df), nl=not as_json)


# --- demo -------------------------------------------------------------------------------------------------------
@main.command("demo")
@click.option("--out", default="out/demo", show_default=True, type=click.Path(file_okay=False))
@click.option("--cows", type=ranged("cows"), default=40, show_default=True, help="cows in the simulated herd")
@click.option("--duration", type=ranged("duration"), default=40.0, show_default=True, help="seconds to simulate")
@click.option("--seed", type=ranged("seed"), default=0, show_default=True)
@click.option("--horizons", default="12", show_default=True,
              help="prediction horizons for Table 1 (8,12,20: the paper's three, three times as long)")
def demo_cmd(out: str, cows: int, duration: float, seed: int, horizons: str) -> None:
    """The whole mission on an embedded default: simulate a herd bag -> fuse-lidar -> Parquet -> track metrics ->
    bench -> Table 1 -> respond (a Fig. 4-style picture of predicted responses to robot paths)."""
    from trajkit.app.demo import run_demo

    run_demo(out, cows, duration, seed, horizons)


# --- ARATH: simulate, fuse-lidar, eval-tracks -------------------------------------------------------------------



@simulate.command("herd")
@click.option("--out", "out", required=True, type=click.Path(), help="bag to write (.bag for ROS1, a folder for ROS2)")
@click.option("--cows", type=ranged("cows"), default=40, show_default=True, help="number of cows (20-150 typical)")
@click.option("--duration", type=ranged("duration"), default=120.0, show_default=True, help="seconds to simulate")
@click.option("--seed", type=ranged("seed"), default=0, show_default=True)
@click.option("--beams", default=16, show_default=True, type=click.Choice(["16", "32"]), help="LiDAR beams")
@click.option("--format", "fmt", default="ros1", show_default=True, type=click.Choice(["ros1", "ros2"]))
@click.option("--storage", default="mcap", show_default=True, type=click.Choice(["mcap", "sqlite3"]),
              help="ROS2 storage plugin (--format ros2 only)")
@click.option("--response", default="point_of_balance", show_default=True,
              help="cow response model (point_of_balance, flight_zone, none)")
@click.option("--response-strength", default=1.0, show_default=True, type=ranged("response_strength"),
              help="scales the response to the robot (0 = the herd ignores it)")
def simulate_herd_cmd(out: str, cows: int, duration: float, seed: int, beams: str, fmt: str, storage: str,
                      response: str, response_strength: float) -> None:
    """Simulate a herd around a driving robot and record LiDAR, camera detections, odometry, tf and truth."""
    from click.core import ParameterSource

    from trajkit.core.errors import TrajkitError
    from trajkit.sim.herd import HerdConfig, simulate_herd

    if fmt == "ros1" and click.get_current_context().get_parameter_source("storage") != ParameterSource.DEFAULT:
        raise TrajkitError("--storage is for ROS2 bags (--format ros2); a ROS1 .bag has no storage plugin")

    cfg = HerdConfig(n_cows=cows, duration_s=duration, seed=seed, beams=int(beams), response=response,
                     response_strength=response_strength)
    s = simulate_herd(cfg, out, fmt=fmt, storage=storage)
    click.echo(f"wrote {s['bag']} ({fmt}): {s['scans']} scans, {s['odometry']} odometry, {s['detections']} detections")


@main.command("fuse-lidar")
@click.option("--bag", "bags", multiple=True, type=click.Path(),
              help="ROS1 .bag or ROS2 bag folder; repeat for several bags")
@click.option("--bags", "bag_dir", default=None, type=click.Path(),
              help="a folder of bags: its ROS1 *.bag files and ROS2 bag folders, by name")
@click.option("--out", "out", required=True, type=click.Path(),
              help="output folder: <scene>.parquet and scan_rate/<scene>.parquet per bag")
@click.option("--spec", default=None, type=click.Path(), help="pipeline spec (default pipelines/arath.toml)")
@executor_options("Where bags are fused: in this process, bag after bag, or one bag per task on a local process "
                   "pool or as Ray tasks (the same bytes).")
def fuse_lidar_cmd(bags: tuple[str, ...], bag_dir: str | None, out: str, spec: str | None, executor: str,
                   workers: int | None, ray_address: str | None) -> None:
    """LiDAR + camera fusion: ground, clusters, tracks, classes -> the canonical table (15 Hz), one per bag."""
    import time

    from trajkit.robot.fuse_bags import find_bags, fuse_bags
    from trajkit.robot.fusion import fuse_lidar

    chosen = list(bags) + ([str(b) for b in find_bags(bag_dir)] if bag_dir is not None else [])
    t0 = time.perf_counter()
    if len(chosen) == 1 and executor == "local" and workers is None and ray_address is None:
        res, paths = fuse_lidar(chosen[0], out, spec)  # one bag, as before
        el = time.perf_counter() - t0
        c = res.meta["counts"]
        click.echo(f"{res.n_scans} scans in {el:.1f} s ({res.n_scans / el:.0f} scans/s); "
                   f"{c['written_tracks']} tracks written of {c['confirmed_tracks']} confirmed")
        click.echo(f"wrote {paths['table']} and {paths['scan_tracks']}")
        return
    done = fuse_bags(chosen, out, spec, executor=executor, workers=workers, ray_address=ray_address)
    el = time.perf_counter() - t0
    for d in done:
        c = d.result.meta["counts"]
        click.echo(f"{d.bag}: {d.result.n_scans} scans in {d.seconds:.1f} s; {c['written_tracks']} tracks written "
                   f"of {c['confirmed_tracks']} confirmed -> {d.paths['table']}")
    scans = sum(d.result.n_scans for d in done)
    click.echo(f"{len(done)} bag(s), {scans} scans in {el:.1f} s ({scans / el:.0f} scans/s, --executor {executor}); "
               f"wrote {len(done)} table(s) and their scan-rate tracks under {out}")


@main.command("eval-tracks")
@click.option("--bag", required=True, type=click.Path(), help="the simulated bag (with /truth topics)")
@click.option("--tracks", "tracks", required=True, type=click.Path(), help="the fuse-lidar output folder")
@click.option("--spec", default=None, type=click.Path(), help="pipeline spec (default pipelines/arath.toml)")
@click.option("--match", "match_m", type=ranged("match_m"), default=1.0, show_default=True,
              help="match distance (m)")
@click.option("--min-returns", type=ranged("min_returns"), default=10, show_default=True,
              help="true cows with fewer LiDAR returns in a scan are don't-care there (0: all cows count)")
@click.option("--report", default=None, type=click.Path(), help="also write the metrics as a Markdown table here")
def eval_tracks_cmd(bag: str, tracks: str, spec: str | None, match_m: float, min_returns: int,
                    report: str | None) -> None:
    """Compare fused tracks with the simulator's truth: MOTA, IDF1, ID switches, HOTA, RMSE, class accuracy."""
    from trajkit.core.io import write_text_atomic
    from trajkit.robot.fusion import load_spec
    from trajkit.robot.track_eval import evaluate, format_lines, format_markdown

    m = evaluate(bag, tracks, load_spec(spec), match_m=match_m, min_returns=min_returns)
    click.echo(format_lines(m))
    if report:
        write_text_atomic(report, format_markdown(m, f"Tracks vs truth: {bag}"))
        click.echo(f"wrote {report}")


# --- model zoo: train, evaluate, bench ---------------------------------------------------------------------------


