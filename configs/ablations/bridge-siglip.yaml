# Bridge-only ablation of the paper's section 3.4: SigLIP only vision encoder, 8 GPUs, global batch 256.
#   torchrun --nproc_per_node 8 vla_scripts/train.py --config_path configs/ablations/bridge-siglip.yaml
# Hyperparameters: the registered experiment siglip-224px+mx-bridge (prismatic/conf/vla.py); this file adds run-level fields
# and only the overrides listed under `vla:` (checked by tests/configs/test_configs.py).
vla:
  type: siglip-224px+mx-bridge
  # overrides: pretrained starting weights (random without them)
  vision_weights: [/weights/siglip-so400m-224]                                   # one timm checkpoint
  llm_weights: /weights/Llama-2-7b-hf

data_root_dir: /data/open-x-embodiment   # holds bridge_orig/
run_root_dir: runs
run_id: bridge-siglip
wandb_project: openvla
