#!/usr/bin/env bash
# The prepared first GPU run, under 8 minutes on one H100: the real trainer on the tiny config (save, --resume,
# export: NCCL, DCP, CUDA RNG), a QLoRA step from its export, the 7B-shaped LoRA r=32 step (memory, step time, MFU),
# 7B-shaped bf16 predict_action at batch 1 and 8 (greedy / generate / static cache, Hz beside the bandwidth limit),
# bitsandbytes int8 / NF4, deploy.py --compile under concurrent requests (recompilations and CUDA graph recordings
# after warm-up), and compiled predict_action at batch 1 last. One Markdown table on stdout, each row printed as it
# finishes and written to gpu_check_out/gpu_check.json (progress on stderr); parts that did not run say why.
#
#     bash scripts/gpu_check.sh                 # extra flags go to prismatic.bench.gpu_check (--parts lora,inference)
#
# What each part does: prismatic/bench/gpu_check.py. Without a GPU it stops at once and says so; the same code runs
# on the CPU with `python -m prismatic.bench.gpu_check --device cpu --tiny` (tests/bench/test_gpu_check.py).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

if [[ -z "${VIRTUAL_ENV:-}" && -f .venv/bin/activate ]]; then
  # shellcheck disable=SC1091
  . .venv/bin/activate
fi
PYTHON="${PYTHON:-python}"

if ! command -v nvidia-smi >/dev/null 2>&1; then
  echo "gpu_check: no GPU here: nvidia-smi is not installed. Run this on a machine with an NVIDIA GPU" \
       "(or the CPU variant: $PYTHON -m prismatic.bench.gpu_check --device cpu --tiny)." >&2
  exit 2
fi
if ! nvidia-smi -L >/dev/null 2>&1; then
  echo "gpu_check: nvidia-smi finds no usable GPU (driver not loaded or no device):" >&2
  nvidia-smi -L >&2 || true
  exit 2
fi
if ! "$PYTHON" -c "import torch, prismatic" 2>/dev/null; then
  echo "gpu_check: $PYTHON cannot import torch and prismatic: install the project (pip install -e .) or set PYTHON" >&2
  exit 2
fi
if ! "$PYTHON" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  build="$("$PYTHON" -c 'import torch; print(torch.__version__, "CUDA", torch.version.cuda)')"
  echo "gpu_check: nvidia-smi sees a GPU but torch.cuda.is_available() is False (a CPU-only torch build, or a" \
       "driver too old for torch's CUDA): torch $build" >&2
  exit 2
fi

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >&2
# for the subprocesses too (the trainer sets it itself; the policy server does not)
export PYTORCH_ALLOC_CONF="${PYTORCH_ALLOC_CONF:-expandable_segments:True}"
# The driver starts no part after 420 s; the hard limit (SIGINT: the running part stops, the finished rows stay and
# the table says it is partial) keeps the whole check under 8 minutes.
exec timeout --signal=INT --kill-after=15 465 "$PYTHON" -m prismatic.bench.gpu_check --device cuda "$@"
