# Sourced by bench/gpu_check.sh and bench/gpu_train.sh (not run on its own): the interpreter and packages of a GPU
# machine. Sets ROOT (the repo root, also the working directory) and PY, and puts the repo root first on PYTHONPATH
# so that the checked-out trajkit is the one run.
#
# PY: $GPU_PYTHON (or $GPU_CHECK_PYTHON), else the first of .venv/bin/python and python3 whose torch sees a CUDA
# device (a venv made here holds the CPU wheel, while the GPU machine's python3 holds a CUDA one), else the first
# found. With --device cpu among the arguments (a dry run), the first found.
#
# Packages: the GPU machine's image has torch, numpy, pandas, pyarrow, click, tqdm, scipy and matplotlib but not
# pydantic (trajkit.core.config). `make gpu-wheels` downloads pydantic and its dependencies as wheels into
# .whl/ (ignored by git; name it in the device call's carry); where PY lacks pydantic, they are installed here into
# /tmp/trajkit_site, offline, and put on PYTHONPATH.
cd "$(dirname "${BASH_SOURCE[0]}")/.." || exit 2
ROOT=$PWD
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1

CANDIDATES=()
for py in "${GPU_PYTHON:-${GPU_CHECK_PYTHON:-}}" "$ROOT/.venv/bin/python" "$(command -v python3 || true)"; do
  [ -n "$py" ] && [ -x "$py" ] && CANDIDATES+=("$py")
done
[ "${#CANDIDATES[@]}" -gt 0 ] || { echo "gpu: no python found (.venv/bin/python, python3)" >&2; exit 2; }
PY=${CANDIDATES[0]}
if [ -z "${GPU_PYTHON:-${GPU_CHECK_PYTHON:-}}" ] && [[ " $* " != *" --device cpu "* && " $* " != *" --device=cpu "* ]]; then
  for py in "${CANDIDATES[@]}"; do
    if "$py" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
      PY=$py
      break
    fi
  done
fi

if ! "$PY" -c "import pydantic" 2>/dev/null; then
  if compgen -G "$ROOT/.whl/*.whl" >/dev/null; then
    "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/trajkit_site \
      "$ROOT"/.whl/*.whl || { echo "gpu: could not install the wheels in .whl/" >&2; exit 2; }
    export PYTHONPATH="$PYTHONPATH:/tmp/trajkit_site"
    "$PY" -c "import pydantic" 2>/dev/null \
      || { echo "gpu: pydantic still does not import after installing .whl/ (versions? make gpu-wheels)" >&2; exit 2; }
  else
    echo "gpu: $PY lacks pydantic and there is no .whl/ (make gpu-wheels here, then carry .whl)" >&2
    exit 2
  fi
fi

# gpu_run NAME LIMIT ARGS...: bench/NAME.py with ARGS under a hard timeout of LIMIT seconds (SIGINT, then a kill
# 30 s later), everything printed also in DEST/NAME.log, DEST being --out DIR, else $OUT, else out/NAME (the rule of
# the Python scripts); returns the script's exit status, 124 when the timeout killed it.
gpu_run() {
  local name=$1 limit=$2 prev="" dest rc
  shift 2
  dest=${OUT:-$ROOT/out/$name}
  for arg in "$@"; do
    case "$arg" in --out=*) dest=${arg#--out=} ;; esac
    [ "$prev" = "--out" ] && dest=$arg
    prev=$arg
  done
  mkdir -p "$dest" || return 2
  echo "$name: $PY, output in $dest" | tee "$dest/$name.log"
  timeout --signal=INT --kill-after=30 "$limit" "$PY" "$ROOT/bench/$name.py" "$@" 2>&1 | tee -a "$dest/$name.log"
  rc=${PIPESTATUS[0]}
  [ "$rc" -eq 124 ] && echo "$name: killed after $limit s" | tee -a "$dest/$name.log"
  return "$rc"
}
