# OpenVLA 7B pretraining on the paper's OXE mixture (64 GPUs x 32 = global batch 2048, lr 2e-5 constant,
# fine-tuned vision, bf16, until action-token accuracy passes 95 %).
#   torchrun --nnodes 8 --nproc_per_node 8 ... vla_scripts/train.py --config_path configs/pretrain/openvla-7b-oxe-magic-soup-plus.yaml
# (configs/launch/ has a multi-node torchrun script and a SLURM file). Any field can be overridden after it:
#   ... --config_path THIS.yaml --run_id my-run --vla.per_device_batch_size 16
#
# The experiment's hyperparameters live in the registry (prismatic/conf/vla.py) and are not repeated here: this
# file names the experiment and sets only run-level fields and the overrides it lists under `vla:`
# (tests/configs/test_configs.py checks that nothing else differs from the registry).
vla:
  type: prism-dinosiglip-224px+mx-oxe-magic-soup-plus
  # overrides: the paper started from pretrained towers and Llama-2; without these they start random
  vision_weights: [/weights/dinov2-vitl14-reg4, /weights/siglip-so400m-224]   # timm checkpoints, DINOv2 first
  llm_weights: /weights/Llama-2-7b-hf                                          # a local HF Llama-2 directory

data_root_dir: /data/open-x-embodiment
run_root_dir: runs
run_id: openvla-7b-oxe-magic-soup-plus
wandb_project: openvla
