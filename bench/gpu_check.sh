#!/usr/bin/env bash
# gpu_check: does `--device cuda` work, and how fast is it? (issue 12, "The GPU path, ready")
#
# Run from anywhere on a machine with an NVIDIA GPU and torch built with CUDA; it downloads nothing and needs no
# data (it generates a small deterministic table). The interpreter and packages: bench/gpu_env.sh (the first
# python whose torch sees a CUDA device, GPU_PYTHON=... picks one; carried wheels for what the image lacks), with
# the repo root first on PYTHONPATH so that the checked-out trajkit is the one tested.
#
#   bench/gpu_check.sh                        # the full check: a few minutes on an H100 (budget: --budget-s 360)
#   bench/gpu_check.sh --device cpu --windows 64 --val-windows 32 --epochs 1   # dry run of the logic, no GPU
#   bench/gpu_check.sh --help                 # every option (sizes, tolerances, models)
#
# It trains RRNN-Vel and SLSTM for 2 epochs of 512 windows with TrainConfig(device="cuda") and on the CPU, prints
# windows/s, and checks that the CUDA-trained model predicts and samples what the same model moved to the CPU does
# (1e-4), that a save/load round trip and evaluate_model agree, and that same-seed CPU and CUDA runs reach similar
# losses. Figures go to --out DIR (relative to the repo root), else $OUT, else out/gpu_check/: gpu_check.json
# (every figure and check), gpu_check.txt (the summary) and gpu_check.log (everything printed).
# Exit status: 0 all checks passed, 1 a check failed, 3 no CUDA device (the script is ready but was not run),
# 4 the time budget ran out, 124 the hard timeout (GPU_CHECK_TIMEOUT seconds, default 600) killed it.
set -u
. "$(dirname "$0")/gpu_env.sh" "$@"  # ROOT, PY, PYTHONPATH, carried wheels
gpu_run gpu_check "${GPU_CHECK_TIMEOUT:-600}" "$@"
