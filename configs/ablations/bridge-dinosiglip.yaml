# Bridge-only ablation of the paper's section 3.4: DINOv2 + SigLIP fused vision encoder, 8 GPUs, global batch 256.
#   torchrun --nproc_per_node 8 vla_scripts/train.py --config_path configs/ablations/bridge-dinosiglip.yaml
# Hyperparameters: the registered experiment prism-dinosiglip-224px+mx-bridge (prismatic/conf/vla.py); this file adds run-level fields
# and only the overrides listed under `vla:` (checked by tests/configs/test_configs.py).
vla:
  type: prism-dinosiglip-224px+mx-bridge
  # overrides: pretrained starting weights (random without them)
  vision_weights: [/weights/dinov2-vitl14-reg4, /weights/siglip-so400m-224]   # timm checkpoints, DINOv2 first
  llm_weights: /weights/Llama-2-7b-hf

data_root_dir: /data/open-x-embodiment   # holds bridge_orig/
run_root_dir: runs
run_id: bridge-dinosiglip
wandb_project: openvla
