# LoRA fine-tuning (r=32) of the released OpenVLA 7B on LIBERO-goal, one GPU, batch 16, lr 5e-4, image
# augmentation, 50k steps (the paper's appendix).
#   python vla_scripts/train.py --config_path configs/finetune/lora-libero-goal.yaml
# Hyperparameters: the registered experiment openvla-7b+lora-libero-goal (prismatic/conf/vla.py); this file sets
# only run-level fields (checked by tests/configs/test_configs.py). Override anything after it, e.g.
#   ... --config_path THIS.yaml --vla.quantize_4bit true      (QLoRA on one CUDA GPU)
vla:
  type: openvla-7b+lora-libero-goal

pretrained_checkpoint: /ckpts/openvla-7b      # a local copy of openvla/openvla-7b (the released HF layout)
data_root_dir: /data/libero                   # holds libero_goal_no_noops/
run_root_dir: runs
run_id: openvla-7b-lora-libero-goal
wandb_project: openvla
