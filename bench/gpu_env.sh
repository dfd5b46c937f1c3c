# Sourced by bench/gpu_check.sh and bench/gpu_train.sh (not run on its own): the interpreter and packages of a GPU
# machine. Sets ROOT (the repo root, also the working directory) and PY, and puts the repo root first on PYTHONPATH
# so that the checked-out trajkit is the one run.
#
# PY: $GPU_PYTHON (or $GPU_CHECK_PYTHON), else the first of .venv/bin/python and python3 whose torch sees a CUDA
# device (a venv made here holds the CPU wheel, while the GPU machine's python3 holds a CUDA one), else the first
# found. With --device cpu among the arguments (a dry run), the first found.
#
# Packages: the GPU machine's image has torch, numpy, pandas, pyarrow, click, tqdm, scipy and matplotlib but not
# pydantic (trajkit.core.config). `make gpu-wheels` downloads pydantic and its three dependencies as wheels into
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
  else
    echo "gpu: $PY lacks pydantic and there is no .whl/ (make gpu-wheels here, then carry .whl)" >&2
    exit 2
  fi
fi
