"""The planted response (issue 22, item 4): can RRNN-Vel learn a response to the robot's plan at all?

Writes the planted world's truth table (`trajkit simulate planted-truth`, training seeds 0..; trajkit.sim.planted:
agents pushed straight away from the robot's next position R^{t+1} within 3 m at 1 m/s per metre inside, the robot
on random stops, turns and speed changes), trains RRNN-Vel and its no-robot ablation on it (`trajkit train`, each
with the same budget; validation on a seeded 256 windows so an epoch is mostly training), and scores both with
`trajkit eval-response --scenario planted` (held-out seeds from 10000) against the simulator's counterfactual truth.

Figures: the rank correlation R of predicted and true disturbance across the robot paths (RRNN-Vel's), the
magnitude ratio M = RRNN-Vel's mean predicted disturbance / the true one, and the ablation ratio A = the ablation's
predicted disturbance / the true one. Targets: R >= 0.9, 0.7 <= M <= 1.3, A <= 0.1. The last line is

    planted response: rank corr R, magnitude ratio M, ablation ratio A (N s)

with N the wall time of the whole run. Printed before it: each model's one-step response (the change of its first
predicted step when R^{t0+1} moves 0.5 m towards and away from the nearest agent, as a share of the plant's: 1 for
the plant, 0 for a model blind to the robot), the diagnosis of docs/counterfactual.md, "Planted response".
`--tiny` is a smoke run of a few minutes (few seeds, windows and starts).

Usage: PYTHONPATH=. .venv/bin/python bench/planted_response.py [--tiny] [--seeds 40] [--epochs 12]
    [--windows 3000] [--batch-size 16] [--obs 4] [--pred 8] [--starts 30] [--paths 10] [--out out/planted]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
import tomllib
from pathlib import Path

import numpy as np

from trajkit.app import train_named
from trajkit.app.response_eval import run_eval_response
from trajkit.app.response_starts import SCENARIOS, make_start, observed_agents, start_batch
from trajkit.app.truth_tables import write_planted_table
from trajkit.core.config import toml_text
from trajkit.eval.respond import load_model
from trajkit.models import registry
from trajkit.planning.scoring import predict_paths
from trajkit.sim.behaviour import linear_push
from trajkit.table.schema import GRID_HZ

MODELS = ("rrnn_vel", "rrnn_vel_norobot")
TRAIN_OVERRIDES = {"max_val_windows": 256, "max_rollout_windows": 64, "patience": 0}
"""[train] keys of the bench's configs on top of the zoo's: a small seeded validation set, no early stop."""


def bench_config(name: str, out: Path, lr: float | None) -> Path:
    """The zoo config of `name` (its base's keys merged in) with TRAIN_OVERRIDES (and `lr`), written to `out`."""
    sections = {k: dict(v) for k, v in registry.load_config(name).items() if k in ("model", "train")}
    sections["train"].update(TRAIN_OVERRIDES)
    if lr is not None:
        sections["train"]["lr"] = lr
    path = out / f"{name}.toml"
    path.write_text(toml_text(sections))
    tomllib.loads(path.read_text())  # written as it will be read
    return path


def one_step_ratio(model_dir: Path, starts: int = 8, shift_m: float = 0.5) -> float:
    """How much of the plant's one-step response the model predicts: at each held-out planted start, R^{t0+1} (the
    robot parked there) moved `shift_m` towards and away from the nearest agent; the model's change of that agent's
    first predicted step, projected on the plant's change (median over the starts; 1: the plant, 0: blind)."""
    model = load_model(str(model_dir))
    obs, pred = int(model.horizon["obs_len"]), int(model.horizon["pred_len"])
    sc = SCENARIOS["planted"]
    assert sc.planted is not None
    ratios = []
    for m in range(starts):
        st = make_start(sc, m, obs, pred)
        agents = observed_agents(st.animals, st.robot)
        batch = start_batch(st, agents, obs, pred)
        x = st.animals[agents[np.flatnonzero(batch.target[0].numpy())], -1]
        i = int(np.argmin(np.hypot(*(x - st.robot[-1]).T)))
        u = (x[i] - st.robot[-1]) / max(float(np.hypot(*(x[i] - st.robot[-1]))), 1e-9)
        paths = np.stack([np.repeat(st.actual[:1], pred, 0) + s * u for s in (-shift_m, shift_m)])
        step = predict_paths(model, batch, paths)[:, i, 0, :2] - x[i]
        true = np.stack([linear_push(x[i : i + 1], p[0], sc.planted.radius_m, sc.planted.gain)[0] for p in paths])
        dm, dt = step[1] - step[0], (true[1] - true[0]) / GRID_HZ
        if dt @ dt > 0:
            ratios.append(float(dm @ dt / (dt @ dt)))
    return float(np.median(ratios)) if ratios else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tiny", action="store_true", help="a smoke run: 4 seeds, 200 windows, 2 epochs, 5 starts")
    ap.add_argument("--seeds", type=int, default=40, help="training worlds of 120 s (seeds 0..)")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--windows", type=int, default=3000, help="training windows per epoch (seeded draw)")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=None, help="Adam learning rate (default: the zoo's, 0.003)")
    ap.add_argument("--workers", type=int, default=1, help="data-parallel training processes (trajkit train)")
    ap.add_argument("--obs", type=int, default=4)
    ap.add_argument("--pred", type=int, default=8)
    ap.add_argument("--starts", type=int, default=30)
    ap.add_argument("--paths", type=int, default=10)
    ap.add_argument("--out", default="out/planted")
    a = ap.parse_args()
    if a.tiny:
        a.seeds, a.windows, a.epochs, a.starts = 4, 200, 2, 5
    t_all = time.perf_counter()
    out = Path(a.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    table = write_planted_table(out / "table", a.seeds, 120.0 if not a.tiny else 60.0).parent
    fit_s: dict[str, float] = {}
    for name in MODELS:
        t0 = time.perf_counter()
        print(train_named(name, table, a.obs, a.pred, out / name, config_path=bench_config(name, out, a.lr),
                          epochs=a.epochs, max_train_windows=a.windows, batch_size=a.batch_size,
                          workers=a.workers), flush=True)
        fit_s[name] = time.perf_counter() - t0
    rep = run_eval_response([str(out / n) for n in MODELS], "planted", a.paths, a.starts, out / "eval")
    print(rep["markdown"])
    rows = {r["model"]: r for r in rep["models"]}
    vel, abl = rows["rrnn_vel"], rows["rrnn_vel_norobot"]
    true_d = vel["true_disturbance"]
    r_corr, m_ratio, a_ratio = vel["spearman"], vel["pred_disturbance"] / true_d, abl["pred_disturbance"] / true_d
    step_ratio = {n: one_step_ratio(out / n) for n in MODELS}
    load = os.getloadavg()[0]
    summary = {"rank_corr": r_corr, "magnitude_ratio": m_ratio, "ablation_ratio": a_ratio,
               "response_error_mm": {n: 1000 * rows[n]["response_error"] for n in rows},
               "cf_fde_m": {n: rows[n]["cf_fde"] for n in rows}, "true_disturbance_mm": 1000 * true_d,
               "one_step_ratio": step_ratio, "fit_s": fit_s, "load_1min": load, "args": vars(a)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    for n in MODELS:
        print(f"{n}: fitted in {fit_s[n]:.0f} s; response error {1000 * rows[n]['response_error']:.2f} mm, "
              f"CF FDE {rows[n]['cf_fde']:.3f} m; one-step response {step_ratio[n]:.3f} of the plant's")
    ok = r_corr >= 0.9 and 0.7 <= m_ratio <= 1.3 and a_ratio <= 0.1
    print(f"targets (R >= 0.9, 0.7 <= M <= 1.3, A <= 0.1): {'met' if ok else 'not met'}; load average {load:.1f}")
    print(f"planted response: rank corr {r_corr:.2f}, magnitude ratio {m_ratio:.2f}, ablation ratio {a_ratio:.2f} "
          f"({time.perf_counter() - t_all:.0f} s)")


if __name__ == "__main__":
    main()
