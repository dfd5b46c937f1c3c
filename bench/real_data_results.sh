#!/usr/bin/env bash
# The real-data results of docs/results.md (issue 11): DUT and CITR with the robot-input ablation, and the ETH/UCY
# leave-one-out benchmark. Each bench caches its trained models under its --out, so an interrupted run resumes
# (with the same code: the cache key hashes the package).
# Usage: bash bench/real_data_results.sh [citr|citr_long|dut|eth_ucy|all]   (tables from `make citr-parquet dut-parquet
# eth-ucy-parquet`, in out/). The budgets below are what this project's 2-core CPU machine afforded in one session
# (three runs side by side, one torch thread each); larger budgets are the same commands with other numbers.
# The figures of docs/results.md (issue 11) were made at commit 487dee1, before issue 12 made the paper forms the
# defaults: at later commits "all" is the paper rows and the labelled variants, and the numbers differ.
set -euo pipefail
BIN=${BIN:-.venv/bin}
OUT=${OUT:-out}
what=${1:-all}
run() { echo "+ $*"; "$@"; }
if [[ $what == citr || $what == all ]]; then
  run "$BIN/trajkit" bench --data "$OUT/citr" --models all --horizons 8,12,20 --epochs 4 --max-train-windows 1000 \
    --max-val-windows 300 --max-test-windows 300 --k 20 --out "$OUT/results/citr"
fi
if [[ $what == citr_long || $what == all ]]; then
  # the ablation pair alone, longer: does knowing the cart help once RRNN-Vel has trained for longer?
  run "$BIN/trajkit" bench --data "$OUT/citr" --models rrnn_vel,rrnn_vel_norobot --horizons 12 --epochs 10 \
    --max-train-windows 2000 --max-val-windows 300 --max-test-windows 300 --k 20 --out "$OUT/results/citr_long"
fi
if [[ $what == dut || $what == all ]]; then
  # DUT windows hold 35-70 pedestrians: a full graph is 1000-5000 edges per step, so the graph models train at
  # 0.5-2 windows/s here; a small budget, no sampling (horizon 12 in one run, 8 and 20 in another)
  run "$BIN/trajkit" bench --data "$OUT/dut" --models all --horizons 12 --epochs 2 --max-train-windows 300 \
    --max-val-windows 100 --max-test-windows 200 --k 0 --out "$OUT/results/dut"
  run "$BIN/trajkit" bench --data "$OUT/dut" --models all --horizons 8,20 --epochs 2 --max-train-windows 300 \
    --max-val-windows 100 --max-test-windows 200 --k 0 --out "$OUT/results/dut_h8_20"
fi
if [[ $what == eth_ucy || $what == all ]]; then
  # RRNN-Vel is left out here: on students01 (up to 60 people at once) it trains at under 1 window/s on this machine.
  # slstm_dispin (displacement input) beside slstm (position input): what the input form does to leave-one-out
  run "$BIN/trajkit" bench --data "$OUT/eth_ucy" --models ctrv,red,slstm,slstm_dispin --protocol leave-one-out \
    --obs 8 --pred 12 --epochs 4 --max-train-windows 1000 --max-val-windows 300 --k 20 --out "$OUT/results/eth_ucy"
fi
