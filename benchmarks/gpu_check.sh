#!/usr/bin/env bash
# The GPU check: on one CUDA GPU, in under 10 minutes, writes to one results file
#   a. the machine: nvidia-smi; Python, torch, CUDA and cuDNN versions
#   b. on the pixel-reach fixture (no MuJoCo rendering): ms per update (batch 256) of td3_alix and
#      td3_noaug, and frames/s of their training runs, eager, fast path (bf16 + channels_last),
#      compiled and compiled fast path: benchmarks/bench_td3.py and benchmarks/bench_e2e.py
#   c. pytest -m gpu tests/test_gpu.py: CUDA against the CPU, and the host syncs of an update
#   d. the same benchmarks on dmc-cheetah-run (bench_e2e.py after the paper's 2000 random agent steps)
# Each step has its own time limit (`timeout`; --dry-run lists them): with --bundle's install they add
# up to under 10 minutes (the compiled rows compile on a cold cache). A failing step is recorded in the file (its output and exit status) and the
# check goes on; it exits 1 if any failed. It has not been run on a GPU yet.
#
#     bash benchmarks/gpu_check.sh [--out FILE]       # $PYTHON (default .venv/bin/python)
#     bash benchmarks/gpu_check.sh --bundle DIR [--out FILE]
#     bash benchmarks/gpu_check.sh --dry-run [...]    # lists each step, its limit and command
#
# --bundle DIR (air-gapped machines): DIR is what benchmarks/gpu_bundle.py wrote on a connected machine
# for this machine's Python and platform. Its parts are checked against their sha256 and its wheels
# installed with `pip install --no-index` into $PYTHON (default python3), which must already have a
# CUDA torch: torch is never installed from the bundle. Run from this checkout (the benchmarks and
# tests come from it). FILE defaults to gpu_check_results.txt in the current folder.
# CHECK_DEVICE=cpu runs the same steps on the CPU at tiny sizes, eager only, without nvidia-smi and
# the GPU tests: for testing the install path only. Needs a MuJoCo GL backend (MUJOCO_GL, default egl).
set -euo pipefail

fail() {
    echo "gpu_check.sh: error: $1" >&2
    exit 2
}

BUNDLE="" OUT=gpu_check_results.txt DRY_RUN=0
while (($#)); do
    case $1 in
        --bundle | --out) (($# >= 2)) || fail "$1 needs a value"; [[ $1 == --bundle ]] && BUNDLE=$2 || OUT=$2; shift 2 ;;
        --dry-run) DRY_RUN=1; shift ;;
        *) fail "unknown option '$1' (allowed: --bundle DIR, --out FILE, --dry-run)" ;;
    esac
done
DEVICE=${CHECK_DEVICE:-cuda}
[[ $DEVICE == cuda || $DEVICE == cpu ]] || fail "CHECK_DEVICE='$DEVICE': allowed cuda (default) or cpu"
if [[ -n $BUNDLE ]]; then
    [[ -f $BUNDLE/manifest.json ]] || fail "--bundle '$BUNDLE': no manifest.json there (the folder gpu_bundle.py --out wrote)"
    BUNDLE=$(realpath "$BUNDLE")
    PY=${PYTHON:-python3}
else
    PY=${PYTHON:-}
fi
[[ $PY != */* || $PY == /* ]] || PY=$PWD/$PY # a venv's python is a link: kept, not resolved
OUT=$(realpath -m "$OUT")
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
export MUJOCO_GL="${MUJOCO_GL:-egl}"

if [[ $DEVICE == cuda ]]; then
    ROWS=eager,fast,compiled,compiled-fast
    TD3_SIZE=(--batch 256 --repeats 5)
    FIXTURE_E2E_SIZE=(--updates 100 --repeats 2 --learning-starts 500)
    DMC_E2E_SIZE=(--updates 100 --repeats 2 --learning-starts 2000)
else
    ROWS=eager
    TD3_SIZE=(--batch 8 --repeats 1 --hidden-dim 32)
    FIXTURE_E2E_SIZE=(--updates 2 --repeats 1 --learning-starts 16 --batch 8 --hidden-dim 32)
    DMC_E2E_SIZE=("${FIXTURE_E2E_SIZE[@]}")
fi

FAILED=()
# step NAME LIMIT_S COMMAND...: COMMAND under `timeout LIMIT_S`, its output to the terminal and $OUT;
# returns its exit status, recorded in $OUT and in FAILED
step() {
    local name=$1 limit=$2 status=0 start=$SECONDS
    shift 2
    if ((DRY_RUN)); then
        local shown=() arg
        for arg; do [[ $arg == *$'\n'* ]] && shown+=("<script>") || shown+=("$arg"); done
        printf '%s\t%s\t%s\n' "$limit" "$name" "${shown[*]}"
        return 0
    fi
    printf '\n== %s\n' "$name" | tee -a "$OUT"
    timeout "$limit" "$@" 2>&1 | tee -a "$OUT" || status=$?
    if ((status)); then
        FAILED+=("$name")
        local why="exit $status"
        ((status == 124)) && why="time limit of $limit s"
        echo "-- $name: FAILED ($why)" | tee -a "$OUT"
    else
        echo "-- $name: ok ($((SECONDS - start)) s)" | tee -a "$OUT"
    fi
    return "$status"
}

finish() {
    ((DRY_RUN)) && exit 0
    if ((${#FAILED[@]})); then
        printf 'gpu_check.sh: %d step(s) failed: %s\n' "${#FAILED[@]}" "$(IFS=,; echo "${FAILED[*]}")" | tee -a "$OUT"
    else
        echo "gpu_check.sh: done, every step ok" | tee -a "$OUT"
    fi
    echo "gpu_check.sh: results in $OUT"
    exit $((${#FAILED[@]} > 0))
}

if ((!DRY_RUN)); then
    [[ -z $BUNDLE ]] || "$PY" -c "import torch" 2>/dev/null ||
        fail "$PY cannot import torch: --bundle installs into a Python that already has the machine's CUDA torch (PYTHON=...)"
    echo "gpu_check.sh $(date -u +%Y-%m-%dT%H:%M:%SZ), device $DEVICE, ${BUNDLE:+bundle $BUNDLE, }python $PY" >"$OUT"
fi

if [[ -n $BUNDLE ]]; then
    WHEELS="<a new temporary folder>"
    ((DRY_RUN)) || WHEELS=$(mktemp -d)
    trap '((DRY_RUN)) || rm -rf "$WHEELS"' EXIT
    # the parts' sha256, then pip from the extracted wheels alone; the requirement is the manifest's
    step "install from the bundle" 90 bash -c '
        set -euo pipefail
        requirement=$("$0" benchmarks/gpu_bundle.py --unpack "$1" --to "$2")
        read -ra requirements <<<"$requirement"
        "$0" -m pip install --no-compile --no-index --find-links "$2" "${requirements[@]}"' "$PY" "$BUNDLE" "$WHEELS" || finish
fi

# a. the machine
[[ $DEVICE == cpu ]] || step "machine: nvidia-smi" 10 nvidia-smi || true
step "machine: python, torch, CUDA, cuDNN" 15 "$PY" -c '
import sys

import torch

print(f"python {sys.version.split()[0]}, torch {torch.__version__}, CUDA {torch.version.cuda}, "
      f"cuDNN {torch.backends.cudnn.version()}, {torch.get_num_threads()} torch CPU threads")
if sys.argv[1] == "cuda" and not torch.cuda.is_available():
    sys.exit("torch.cuda.is_available() is False: this torch has no CUDA or sees no GPU")
if torch.cuda.is_available():
    print(f"GPU: {torch.cuda.get_device_name()}")
' "$DEVICE" || finish

# b, d. ms per update and frames/s on one env: bench_rows ENV_ID TD3_LIMIT_S E2E_LIMIT_S E2E_SIZE...
bench_rows() {
    local env=$1 td3_limit=$2 e2e_limit=$3
    shift 3
    step "$env: ms per update (bench_td3.py)" "$td3_limit" \
        "$PY" benchmarks/bench_td3.py --env "$env" --device "$DEVICE" --rows "$ROWS" "${TD3_SIZE[@]}" || true
    step "$env: frames/s while learning (bench_e2e.py)" "$e2e_limit" \
        "$PY" benchmarks/bench_e2e.py --env "$env" --device "$DEVICE" --rows "$ROWS" "$@" || true
}

bench_rows pixel-reach 100 70 "${FIXTURE_E2E_SIZE[@]}"
# c. CUDA against the CPU, host syncs
[[ $DEVICE == cpu ]] || step "tests/test_gpu.py" 75 "$PY" -m pytest -q -m gpu tests/test_gpu.py || true
bench_rows dmc-cheetah-run 100 100 "${DMC_E2E_SIZE[@]}"
finish
