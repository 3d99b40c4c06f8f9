#!/usr/bin/env bash
# SLURM: the paper's 7B OXE pretraining on 8 nodes x 8 GPUs (64 ranks, global batch 2048).
#   sbatch configs/launch/slurm.sbatch                                   (from the repository root)
#   CONFIG=configs/ablations/bridge-dinosiglip.yaml sbatch --nodes 1 configs/launch/slurm.sbatch --run_id bridge-1
# Arguments after the file name are draccus overrides. One torchrun per node; torchrun starts the 8 ranks.
# Resubmitting with `--resume true` continues from the latest complete checkpoint, on any number of ranks (README).
#SBATCH --job-name=openvla
#SBATCH --nodes=8
#SBATCH --ntasks-per-node=1
#SBATCH --gpus-per-node=8
#SBATCH --cpus-per-task=64
#SBATCH --time=72:00:00
#SBATCH --output=%x-%j.out
set -euo pipefail

CONFIG=${CONFIG:-configs/pretrain/openvla-7b-oxe-magic-soup-plus.yaml}
MASTER_ADDR=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
MASTER_PORT=${MASTER_PORT:-29500}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-8}

cd "${SLURM_SUBMIT_DIR:-.}"
# . .venv/bin/activate      # or your cluster's module / conda environment
srun --kill-on-bad-exit=1 torchrun \
  --nnodes "$SLURM_JOB_NUM_NODES" --nproc_per_node "${GPUS_PER_NODE:-8}" \
  --rdzv_backend c10d --rdzv_endpoint "$MASTER_ADDR:$MASTER_PORT" --rdzv_id "$SLURM_JOB_ID" \
  vla_scripts/train.py --config_path "$CONFIG" "$@"
