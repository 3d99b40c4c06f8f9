#!/usr/bin/env bash
# Multi-node training with torchrun: run this same script on every node (NODE_RANK 0 .. NNODES-1).
#   MASTER_ADDR=node0.cluster NNODES=8 NODE_RANK=$i bash configs/launch/torchrun_multinode.sh
# CONFIG picks the recipe (default: the paper's 7B OXE pretraining, 8 nodes x 8 GPUs = its 64 ranks); any further
# arguments are draccus overrides appended after the file, e.g.  ... torchrun_multinode.sh --run_id try2 --resume true
# All nodes must see the same run directory (shared storage) and the same data_root_dir.
set -euo pipefail

CONFIG=${CONFIG:-configs/pretrain/openvla-7b-oxe-magic-soup-plus.yaml}
NNODES=${NNODES:-8}
NODE_RANK=${NODE_RANK:?set NODE_RANK to the index of this node, 0 .. NNODES-1}
GPUS_PER_NODE=${GPUS_PER_NODE:-8}
MASTER_ADDR=${MASTER_ADDR:?set MASTER_ADDR to the host name of node 0}
MASTER_PORT=${MASTER_PORT:-29500}

cd "$(dirname "$0")/../.."
exec torchrun \
  --nnodes "$NNODES" --node_rank "$NODE_RANK" --nproc_per_node "$GPUS_PER_NODE" \
  --rdzv_backend c10d --rdzv_endpoint "$MASTER_ADDR:$MASTER_PORT" --rdzv_id "${RDZV_ID:-openvla}" \
  vla_scripts/train.py --config_path "$CONFIG" "$@"
