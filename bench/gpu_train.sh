#!/usr/bin/env bash
# gpu_train: issue 23's training on a GPU machine, and a slice of issue 24's campaign, within one 9-minute device
# call; weights, curves and logs under $OUT so they come back (bench/gpu_train.py says what each part does).
#
# Prepare here (2-core machine): the tables and the wheels the GPU image lacks, then one device call:
#   make citr-parquet dut-parquet gpu-wheels
#   device run, carry [".whl", "out/citr", "out/dut", "out/campaign/zoo", "out/train_speed"], timeout_s 590
#   (the last two where they exist: the campaign's runs in progress, and train_speed.json for --reference):
#     bench/gpu_train.sh                       # budget 480 s: the speed part (30 %), then the campaign slice
#   back here, with no local campaign runner going: tar xzf <files_at>/campaign_slice.tar.gz
#     (finished runs into bench/campaigns/zoo/, the runs in progress with their checkpoints into out/campaign/zoo/)
# Dry run of the logic without a GPU (seconds; C.toml a small campaign of your own, not zoo.toml, whose finished
# runs would land in bench/campaigns/zoo):
#   bench/gpu_train.sh --device cpu --windows 32 --epochs 1 --dut '' --campaign C.toml --only '' --budget-s 60
# Every option: bench/gpu_train.sh --help. Exit status: the script's, or 124 when the hard timeout (GPU_TRAIN_TIMEOUT
# seconds, default 560) killed it.
set -u
. "$(dirname "$0")/gpu_env.sh" "$@"  # ROOT, PY, PYTHONPATH, carried wheels
gpu_run gpu_train "${GPU_TRAIN_TIMEOUT:-560}" "$@"
