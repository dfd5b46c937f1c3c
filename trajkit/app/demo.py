"""`trajkit demo` (`make demo`): the mission end to end on an embedded default, ending in a picture: simulate a herd
bag -> `trajkit fuse-lidar` -> the Parquet table -> track metrics against the simulator's truth -> `trajkit bench
--models all --quick` -> `trajkit respond` of RRNN-Vel on the moment the robot is closest to the most cows: the shipped
herd model (SHIPPED_HERD, trained to convergence by the campaign) where this build has it, else the quick bench's, and
the demo says which."""

from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np

from trajkit.core.errors import TrajkitError
from trajkit.core.io import check_writable, write_text_atomic
from trajkit.core.ranges import check_range
from trajkit.eval.benchmark import BenchConfig, parse_horizons, run_bench
from trajkit.eval.respond import run_respond
from trajkit.models import pretrained, registry
from trajkit.models.base import read_model_meta
from trajkit.robot.fusion import fuse_lidar, load_spec
from trajkit.robot.track_eval import evaluate, format_markdown
from trajkit.sim.herd import HerdConfig, simulate_herd
from trajkit.table.schema import TrackTable, read_table

RESPOND_MODEL = "rrnn_vel"
SHIPPED_HERD = "rrnn_vel@herd_h12"
"""The pretrained model `respond` uses when shipped (trajkit.models.pretrained): RRNN-Vel on the herd, 20+12 steps."""
CLOSE_M = 8.0
"""`respond` is shown at the step with the most cows within this distance of the robot."""


def busiest_time(table: TrackTable, obs_len: int, pred_len: int, hz: float) -> float:
    """The time (s) of the step with the most cows within CLOSE_M of the robot, among the steps with `obs_len`
    steps before them and `pred_len` after (ties: the earliest)."""
    df = table.df
    robot = df.loc[df["controlled"], ["frame", "x", "y"]]
    cows = df.loc[~df["controlled"], ["frame", "x", "y"]].merge(robot, on="frame", suffixes=("", "_r"))
    near = cows[np.hypot(cows["x"] - cows["x_r"], cows["y"] - cows["y_r"]) <= CLOSE_M]
    counts = near.groupby("frame").size()
    lo, hi = robot["frame"].min() + obs_len, robot["frame"].max() - pred_len
    counts = counts[(counts.index >= lo) & (counts.index <= hi)]
    frame = int(counts.idxmax()) if len(counts) else int((lo + hi) // 2)
    return frame / hz


def respond_model(info: dict[str, object]) -> tuple[str, int, int, str]:
    """The model respond shows (a pretrained name or the bench's model folder), its observed and predicted steps, and
    a line saying which it is: the shipped herd model when this build has one, else the quick bench's RRNN-Vel."""
    found = pretrained.shipped()
    if SHIPPED_HERD in found:
        card = pretrained.read_card(found[SHIPPED_HERD])
        hz = card.get("horizon") or read_model_meta(found[SHIPPED_HERD])["horizon"]  # (the card copies model.json's)
        conv = {True: ", converged", False: ", not converged"}.get(card.get("converged"), "")
        return (SHIPPED_HERD, int(hz["obs_len"]), int(hz["pred_len"]),
                f"the shipped herd model {SHIPPED_HERD}: {card.get('steps', '?')} optimiser steps{conv}")
    return (str(info["cache_dir"]), int(str(info["obs"])), int(str(info["horizon"])),
            f"no shipped herd model ({SHIPPED_HERD}) in this build: the quick bench's RRNN-Vel, a few optimiser "
            "steps, not a converged model")


def run_demo(out: str | Path, cows: int, duration: float, seed: int, horizons: str) -> None:
    """The five steps, each announced; ends with a line naming the outputs. The settings and --out are checked
    before the first step, so a mistake stops it at once and writes nothing."""
    herd = HerdConfig(n_cows=cows, duration_s=duration, seed=check_range("seed", seed))
    herd.check()
    chosen = parse_horizons(horizons)
    root = check_writable(out)
    t_start = time.perf_counter()
    bag = root / "herd.bag"
    click.echo(f"[1/5] simulating {cows} cows around a robot for {duration:g} s (16-beam LiDAR, camera, odometry)")
    simulate_herd(herd, bag)
    click.echo(f"[2/5] trajkit fuse-lidar --bag {bag}")
    res, paths = fuse_lidar(bag, root / "table")
    click.echo(f"      {res.n_scans} scans -> {paths['table']}")
    m = evaluate(bag, root / "table", load_spec(None))
    report = root / "tracks_eval.md"
    write_text_atomic(report, format_markdown(m, f"Tracks vs truth: {bag}"))
    click.echo(f"[3/5] tracks vs simulator truth: MOTA {m['MOTA']:.3f}, IDF1 {m['IDF1']:.3f}, "
               f"RMSE {m['RMSE m']:.3f} m")
    click.echo("[4/5] trajkit bench --models all --quick")
    rep = run_bench(BenchConfig(data=str(root / "table"), models=registry.names(), horizons=chosen,
                                quick=True, out=str(root / "bench")))
    click.echo(rep["markdown"])
    info = next((t for t in rep["timings"] if t["model"] == RESPOND_MODEL), None)
    if info is None:
        raise TrajkitError(f"the bench trained no {RESPOND_MODEL} model to show responses with")
    table = read_table(paths["table"])
    hz = table.grid_hz
    model, obs, pred, which = respond_model(info)
    at = busiest_time(table, obs, pred, hz)
    scene = str(table.df["scene"].iloc[0])
    click.echo(f"[5/5] trajkit respond --model {model} --scene {scene} --at {at:.2f}\n      ({which})")
    resp = root / "respond"
    click.echo(run_respond(model, paths["table"], scene, at, resp,
                           paths=["actual", "keep", "left", "right", "stop"], k=10, turn_deg=45.0))
    click.echo(f"done in {time.perf_counter() - t_start:.0f} s. Table 1: {root / 'bench' / 'table1.md'}; response "
               f"figure: {resp / 'response.png'}; track metrics: {report}; table: {paths['table']}; bag: {bag}")
