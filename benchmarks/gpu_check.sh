#!/usr/bin/env bash
# The GPU check: on one CUDA GPU, in under 8 minutes, prints
#   1. ms per update (batch 256) of td3_alix and td3_noaug, float32 and the fast path
#      (bf16 + channels_last), beside the plain-PyTorch DrQ-v2 update: benchmarks/bench_td3.py
#   2. frames/s of whole td3_alix and td3_noaug training runs on dmc-cheetah-run, float32 and the
#      fast path, after the paper's 2000 random agent steps: benchmarks/bench_e2e.py
# Each step has its own time limit (`timeout`); the limits add up to 7.5 minutes.
#
#     bash benchmarks/gpu_check.sh            # from the repository root
#     PYTHON=/path/to/python bash benchmarks/gpu_check.sh
#
# Needs a CUDA build of torch in $PYTHON (default .venv/bin/python) and a MuJoCo GL backend
# (MUJOCO_GL, default egl).
set -euo pipefail

cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"

echo "== machine"
nvidia-smi
"$PY" - <<'EOF'
import sys

import torch

print(f"python {sys.version.split()[0]}, torch {torch.__version__}, CUDA {torch.version.cuda}, "
      f"cuDNN {torch.backends.cudnn.version()}")
if not torch.cuda.is_available():
    sys.exit("gpu_check.sh: torch.cuda.is_available() is False: this torch has no CUDA or sees no GPU")
print(f"GPU: {torch.cuda.get_device_name()}, {torch.get_num_threads()} torch CPU threads")
EOF

echo
echo "== ms per update, batch 256 (bench_td3.py --device cuda)"
timeout 150 "$PY" benchmarks/bench_td3.py --device cuda --batch 256 --repeats 5

echo
echo "== frames/s of training runs, dmc-cheetah-run (bench_e2e.py --device cuda)"
timeout 300 "$PY" benchmarks/bench_e2e.py --device cuda --updates 200 --repeats 2 --learning-starts 2000

echo
echo "gpu_check.sh: done"
