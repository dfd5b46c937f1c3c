#!/usr/bin/env bash
# Run a long command (a bench, a training) in the background on a snapshot of HEAD, so that editing the working tree
# while it runs can neither break it nor change what it computes. A bench reads the zoo configs and imports the
# package lazily: a zoo/*.toml edited mid-run has killed runs, and a changed module would be mixed into one.
#
# The snapshot is a detached git worktree of HEAD beside the repository (made once per commit, reused), with the
# packaged zoo/ and pipelines/ linked into its trajkit/ so that importlib.resources finds them there. The command runs
# from the repository root (relative data and output paths mean what they say) with PYTHONPATH on the snapshot, so
# the `trajkit` console script and `python bench/<script>.py` import the snapshot's trajkit (`python -c` and
# `python -m` would import the root's: cwd comes first for them).
#
# Usage: bash bench/snapshot_run.sh LOG COMMAND...
#   e.g. bash bench/snapshot_run.sh out/results/citr.log .venv/bin/trajkit bench --data out/citr --models all ...
# Prints the snapshot's commit, folder and the background process id. Remove snapshots with
#   git worktree remove --force <folder>   (or `git worktree prune` after deleting them).
set -euo pipefail
if [[ $# -lt 2 ]]; then
  echo "usage: bash bench/snapshot_run.sh LOG COMMAND..." >&2
  exit 2
fi
log=$1
shift
root=$(git rev-parse --show-toplevel)
rev=$(git -C "$root" rev-parse --short HEAD)
if [[ -n $(git -C "$root" status --porcelain --untracked-files=no) ]]; then
  echo "note: the working tree has uncommitted changes; the snapshot is HEAD ($rev) without them" >&2
fi
wt=${SNAPSHOT_DIR:-$(dirname "$root")/$(basename "$root")-snapshot-$rev}
if [[ ! -d $wt ]]; then
  git -C "$root" worktree add --detach "$wt" HEAD >/dev/null
fi
ln -sfn ../zoo "$wt/trajkit/zoo"
ln -sfn ../pipelines "$wt/trajkit/pipelines"
mkdir -p "$(dirname "$log")"
cd "$root"
PYTHONPATH="$wt" OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1} nohup "$@" >"$log" 2>&1 &
echo "running at $rev from $wt: pid $!, log $log"
