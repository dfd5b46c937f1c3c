"""Diagnosis: train one model on one ETH/UCY leave-one-out fold and compare it on the held-out group (test) and on
the validation stretch of its own training scenes (in-distribution), with its per-epoch losses.

Why: a model far off the published figures can be under-trained, broken, or unable to carry over to an unseen scene;
these three read differently here (docs/results.md, the SLSTM finding of issue 11: with position input, validation
NLL on the training scenes rises while training NLL falls). Not a timed test.

    python bench/loo_fold_diagnosis.py --data out/eth_ucy --fold UNIV --model slstm --epochs 8 --train-windows 1000
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from trajkit.eval import protocols
from trajkit.eval.benchmark import BenchConfig
from trajkit.eval.evaluation import evaluate_model
from trajkit.models import registry
from trajkit.models.training import train_config_for
from trajkit.table.windows import load_windows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="out/eth_ucy")
    ap.add_argument("--fold", default="UNIV", help="held-out group: ETH, HOTEL, UNIV, ZARA1, ZARA2")
    ap.add_argument("--model", default="slstm")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--train-windows", type=int, default=1000)
    ap.add_argument("--eval-windows", type=int, default=300, help="windows of each evaluation set (seeded draw)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = BenchConfig(data=args.data, models=[args.model], obs=8, protocol="leave-one-out")
    ws = load_windows(cfg.data, cfg.window_spec(12))
    folds = {f.name: f for f in protocols.make_folds(ws, "leave-one-out")}
    if args.fold not in folds:
        raise SystemExit(f"no fold {args.fold!r}; the data has {', '.join(folds)}")
    fold = folds[args.fold]
    sections = registry.load_config(args.model)
    # no early stopping, so the whole curve shows
    tcfg = train_config_for(args.model, sections, epochs=args.epochs, max_train_windows=args.train_windows,
                            max_val_windows=300, patience=0)
    model = registry.get(args.model)(sections["model"])
    t0 = time.perf_counter()
    for h in model.fit(fold.splits.train, fold.splits.val, tcfg):
        print(json.dumps({k: h[k] for k in ("epoch", "train_loss", "val_loss", "best", "windows_per_s")}), flush=True)
    sets = (("held-out group (test)", fold.splits.test), ("training scenes' validation stretch", fold.splits.val))
    for what, w in sets:
        r = evaluate_model(model, w.limit(args.eval_windows, seed=0), k=0)
        print(f"{args.fold} {args.model} on the {what}: {len(r)} targets, ADE {r['ade_mean_fb'].mean():.2f} m, "
              f"FDE {r['fde_mean_fb'].mean():.2f} m (mean feedback; best-validation weights)", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
