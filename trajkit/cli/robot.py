"""Commands over the robot's plan: respond, plan, herd-truth tables, eval-response, plan-loop."""

from __future__ import annotations

import click

from trajkit.cli.base import MODEL_HELP, csv_list, main, precision_option, ranged, simulate


@main.command("respond")
@precision_option
@click.option("--model-dir", "--model", "model_dir", required=True, type=click.Path(path_type=str),
              help=MODEL_HELP)
@click.option("--data", required=True, type=click.Path(path_type=str), help="Table folder (or one table file).")
@click.option("--scene", required=True, help="Scene name (or dataset/scene) with a controlled agent.")
@click.option("--at", "at", required=True, type=ranged("at"),
              help="Time (s, t = frame / grid rate): the window whose last observed step is nearest it is shown.")
@click.option("--paths", default="actual,keep,left,right,stop", show_default=True,
              help="Robot paths, separated by commas: actual, keep, left, right, stop, faster, slower, or a path of "
                   "--paths-file.")
@click.option("--paths-file", type=click.Path(path_type=str), default=None,
              help="CSV with columns path,step,x,y (step 1..pred_len, world metres); its paths are added.")
@click.option("--k", type=ranged("k"), default=20, show_default=True, help="Samples per path (0: none).")
@click.option("--turn-deg", type=ranged("turn_deg"), default=30.0, show_default=True,
              help="Heading change of left/right over the horizon (degrees).")
@click.option("--root", type=click.Path(path_type=str), default=None,
              help="The dataset's raw folder, for its reference image (default: $TRAJKIT_DATA/<dataset>).")
@click.option("--seed", type=ranged("seed"), default=0, show_default=True, help="Seed of the samples.")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Folder for response.{png,svg,json,parquet}")
def respond_cmd(model_dir: str, data: str, scene: str, at: float, paths: str, paths_file: str | None, k: int,
                turn_deg: float, root: str | None, seed: int, out: str, precision: str) -> None:
    """How a model predicts the agents of one scene to respond to candidate robot futures (after the paper's Fig. 4):
    a figure, the predictions and a Markdown summary."""
    from trajkit.eval.respond import run_respond

    click.echo(run_respond(model_dir, data, scene, at, out, paths=csv_list(paths) or [], paths_file=paths_file, k=k,
                           turn_deg=turn_deg, root=root, seed=seed, precision=precision))


@main.command("plan")
@precision_option
@click.option("--model-dir", "--model", "model_dir", required=True, type=click.Path(path_type=str),
              help=MODEL_HELP)
@click.option("--data", required=True, type=click.Path(path_type=str), help="Table folder (or one table file).")
@click.option("--scene", required=True, help="Scene name (or dataset/scene) with a controlled agent.")
@click.option("--at", "at", required=True, type=ranged("at"),
              help="Time (s): the window whose last observed step is nearest.")
@click.option("--goal", required=True, help="The robot's goal X,Y in world metres.")
@click.option("--turn-rates", type=ranged("turn_rates"), default=8, show_default=True,
              help="Turn rates of the lattice.")
@click.option("--speeds", type=ranged("speeds"), default=8, show_default=True, help="Speeds of the lattice.")
@click.option("--max-turn-deg", type=ranged("max_turn_deg"), default=60.0, show_default=True,
              help="Largest turn rate (deg/s).")
@click.option("--safety-m", type=ranged("safety_m"), default=1.5, show_default=True,
              help="Safety radius around the agents (m).")
@click.option("--max-speed", type=ranged("max_speed"), default=None,
              help="Fastest lattice path (m/s); default: the controlled agent's top speed in its track of the scene.")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Folder for plan.png and plan.json.")
def plan_cmd(model_dir: str, data: str, scene: str, at: float, goal: str, turn_rates: int, speeds: int,
             max_turn_deg: float, safety_m: float, max_speed: float | None, out: str, precision: str) -> None:
    """Rank a lattice of robot paths toward a goal by the model's predicted responses of the agents (progress,
    safety, disturbance): a figure, plan.json and a Markdown table of the best five."""
    from trajkit.app.plan import run_plan

    click.echo(run_plan(model_dir, data, scene, at, goal, out, turn_rates=turn_rates, speeds=speeds,
                        max_turn_deg_s=max_turn_deg, safety_m=safety_m, precision=precision, max_speed=max_speed))


@simulate.command("herd-truth")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Table folder (herd_truth.parquet).")
@click.option("--cows", type=ranged("cows"), default=40, show_default=True, help="Cows per world.")
@click.option("--seeds", type=ranged("seeds"), default=20, show_default=True,
              help="Worlds (scenes), seeds FIRST-SEED.. each.")
@click.option("--first-seed", type=ranged("first_seed"), default=0, show_default=True,
              help="Seed of the first world (< 10000).")
@click.option("--duration", type=ranged("duration"), default=120.0, show_default=True, help="Seconds per world.")
@click.option("--response", default=None, help="Response model (default: the simulator's).")
@click.option("--routes", default="waypoints", show_default=True,
              help="The robot's route: waypoints (a random loop of 12 points) or manoeuvres (stops, turns and speed "
                   "changes at random times, trajkit.sim.routes).")
def herd_truth_cmd(out: str, cows: int, seeds: int, first_seed: int, duration: float, response: str | None,
                   routes: str) -> None:
    """The simulator's ground truth as a canonical table, without sensors: every cow within 10 m of the robot, the
    robot on a random route per world; the training data of models that `trajkit eval-response` judges."""
    from trajkit.app.truth_tables import write_truth_table

    click.echo(f"wrote {write_truth_table(out, cows, seeds, duration, first_seed, response, routes)}")


@simulate.command("planted-truth")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Table folder (planted_truth.parquet).")
@click.option("--seeds", type=ranged("seeds"), default=20, show_default=True,
              help="Worlds (scenes), seeds FIRST-SEED.. each.")
@click.option("--first-seed", type=ranged("first_seed"), default=0, show_default=True,
              help="Seed of the first world (< 10000).")
@click.option("--duration", type=ranged("planted_duration"), default=120.0, show_default=True,
              help="Seconds per world.")
def planted_truth_cmd(out: str, seeds: int, first_seed: int, duration: float) -> None:
    """The planted world's ground truth as a canonical table (trajkit.sim.planted: agents pushed away from the
    robot's next position, the robot on random manoeuvres): the training data of `eval-response --scenario
    planted`."""
    from trajkit.app.truth_tables import write_planted_table

    click.echo(f"wrote {write_planted_table(out, seeds, duration, first_seed)}")


@main.command("eval-response")
@precision_option
@click.option("--model-dir", "--model", "model_dirs", required=True, multiple=True,
              type=click.Path(path_type=str),
              help=MODEL_HELP + " Repeat to compare models (one horizon for all).")
@click.option("--scenario", "scenario_name", default="herd", show_default=True,
              help="herd, herd-small, herd-none, herd-manoeuvres, analytic or planted "
                   "(trajkit.app.response_starts.SCENARIOS).")
@click.option("--paths", "n_paths", type=ranged("n_paths"), default=10, show_default=True,
              help="Robot paths per start (>= 3).")
@click.option("--starts", "n_starts", type=ranged("n_starts"), default=20, show_default=True,
              help="Held-out start states.")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Folder for report.md and report.json.")
def eval_response_cmd(model_dirs: tuple[str, ...], scenario_name: str, n_paths: int, n_starts: int, out: str,
                      precision: str) -> None:
    """Predicted responses against counterfactual truth: the same simulated herd re-run under each robot path;
    counterfactual ADE/FDE, response error and how well each model ranks the paths by the disturbance they cause."""
    from trajkit.app.response_eval import run_eval_response

    click.echo(run_eval_response(list(model_dirs), scenario_name, n_paths, n_starts, out, precision)["markdown"])


@main.command("plan-loop")
@precision_option
@click.option("--model-dir", "--model", "model_dirs", multiple=True, type=click.Path(path_type=str),
              help=MODEL_HELP + " Repeat for several (none: the straight baseline only).")
@click.option("--episodes", type=ranged("episodes"), default=10, show_default=True,
              help="Episodes per policy (held-out herd seeds).")
@click.option("--cows", type=ranged("loop_cows"), default=40, show_default=True, help="Cows in the herd.")
@click.option("--max-s", type=ranged("max_s"), default=60.0, show_default=True, help="Time limit per episode (s).")
@click.option("--replan-s", type=ranged("replan_s"), default=1.0, show_default=True, help="Re-planning period (s).")
@click.option("--safety-weight", type=ranged("safety_weight"), default=1.0, show_default=True,
              help="Cost per metre the closest cow is predicted inside the flight zone.")
@click.option("--crowding-weight", type=ranged("crowding_weight"), default=0.0, show_default=True,
              help="Cost per metre each cow is predicted inside the flight zone (summed over the cows).")
@click.option("--lookahead-s", type=ranged("lookahead_s"), default=5.0, show_default=True,
              help="Seconds ahead each candidate arc is scored (cows held at their last predicted position after "
                   "the model's horizon; 0: the horizon only).")
@click.option("--via-headings", type=ranged("via_headings"), default=0, show_default=True,
              help="Also score routes via a waypoint in this many headings (within +-75 deg of the goal's), then "
                   "on to the goal: a way round the herd that no single arc is (0: the arcs only).")
@click.option("--via-m", type=ranged("via_m"), default=10.0, show_default=True,
              help="The waypoints' distance from the robot (m).")
@click.option("--out", required=True, type=click.Path(path_type=str), help="Folder for report.{md,json}, episode.png.")
def plan_loop_cmd(model_dirs: tuple[str, ...], episodes: int, cows: int, max_s: float, replan_s: float,
                  safety_weight: float, crowding_weight: float, lookahead_s: float, via_headings: int, via_m: float,
                  out: str, precision: str) -> None:
    """The planner in closed loop on the herd simulator: cross the herd to a goal, re-planning every second, against
    driving straight; intrusions into the flight zone, time to goal, planning time."""
    from trajkit.app.closed_loop import run_plan_loop
    from trajkit.planning.loop import LoopSettings

    rep = run_plan_loop(list(model_dirs), episodes, out, LoopSettings(cows=cows, max_s=max_s, replan_s=replan_s,
                                                                     safety_weight=safety_weight,
                                                                     crowding_weight=crowding_weight,
                                                                     lookahead_s=lookahead_s,
                                                                     via_headings=via_headings, via_m=via_m),
                        precision)
    click.echo(rep["markdown"])


