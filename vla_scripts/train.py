"""Train a VLA: pretraining on an OXE mixture, full fine-tuning or LoRA, all through FSDP2, resumable exactly.

    # OpenVLA 7B on 8 GPUs per node (repeat on each node with torchrun's --nnodes / --node_rank / --rdzv flags)
    torchrun --nproc_per_node 8 vla_scripts/train.py --vla.type prism-dinosiglip-224px+mx-oxe-magic-soup-plus \
        --data_root_dir /data/open-x-embodiment --run_root_dir runs
    # LoRA fine-tuning of the released OpenVLA on one GPU
    python vla_scripts/train.py --vla.type openvla-7b+lora-libero-spatial --pretrained_checkpoint openvla-7b \
        --data_root_dir /data/libero
    # a tiny model on the CPU, on the dataset written by scripts/make_tiny_rlds.py
    python vla_scripts/train.py --vla.type tiny+mx-tiny-bridge --data_root_dir /tmp/tiny_rlds --run_id tiny
    # or a recipe file from configs/ (a registered experiment plus run-level fields); flags after it override it
    python vla_scripts/train.py --config_path configs/tiny/tiny-bridge.yaml --vla.max_steps 20

The run itself reads top to bottom in prismatic/training/train.py.
"""

import logging

import draccus

from prismatic.training.train import TrainConfig, train

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    logging.getLogger("absl").setLevel(logging.WARNING)  # tfds's "Load dataset info from ..." per dataset read
    train(draccus.parse(TrainConfig))
